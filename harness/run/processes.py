"""Small things the runner and the suite executor both need about the processes they start."""

from __future__ import annotations

import os
import re
from pathlib import Path

from harness.log.signing import ENV_SIGN_KEY

# a variable whose name has one of these words is a secret of whoever started the runner (the lab's signing
# key, a cloud or registry credential, an ssh agent): the processes under test run as the same user and could
# use it, so they never get it; the run key reaches them on its own pipe
_SECRET_NAME = re.compile(r"(?:^|_)(?:KEYS?|SECRETS?|TOKENS?|PASSWORDS?|PASSWD|PASS|CREDENTIALS?|AUTH|PRIVATE)(?:_|$)")


def process_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    """The environment a plant or controller process (or the warm server they fork from) starts with: this
    process's and ``extra``, without ``$HIL_SIGN_KEY`` or anything else key-like (``_SECRET_NAME``)."""
    env = {**os.environ, **(extra or {})}
    return {k: v for k, v in env.items() if k != ENV_SIGN_KEY and not _SECRET_NAME.search(k.upper())}


def tail(path: Path, n: int = 15) -> str:
    """The last ``n`` lines of a process's log: what a report shows when that process failed."""
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""
