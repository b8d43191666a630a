"""Small things the runner and the suite executor both need about the processes they start."""

from __future__ import annotations

from pathlib import Path


def tail(path: Path, n: int = 15) -> str:
    """The last ``n`` lines of a process's log: what a report shows when that process failed."""
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""
