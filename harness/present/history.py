"""A suite's nights: ``hil suite --history DIR`` keeps each night's summary.json as ``DIR/<suite>-<stamp>.json``,
and the report plots each scenario's key metrics over the last ``NIGHTS`` of them.

Plain copies of summary.json, so a night is readable without this code, and a folder of them can be
pruned, archived or merged by hand; a file that does not parse is left out of the plots, not fatal.
"""

from __future__ import annotations

import datetime as _dt
import json
import shutil
from pathlib import Path

from harness.contract.errors import SuiteError

NIGHTS = 14


def history_folder(d: Path) -> Path:
    """``d``, made if missing; a SuiteError (one line, before anything runs) if it cannot be a folder."""
    if d.exists() and not d.is_dir():
        raise SuiteError(f"--history {d}: not a folder")
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SuiteError(f"--history {d}: cannot make it: {exc.strerror or exc}") from None
    return d


def record_night(summary: Path, d: Path, suite: str, started_at: str) -> Path:
    stamp = _dt.datetime.fromisoformat(started_at).strftime("%Y%m%d-%H%M%S") if started_at else "unknown"
    dest, n = d / f"{suite}-{stamp}.json", 1
    while dest.exists():  # two suites started in the same second are two nights
        n += 1
        dest = d / f"{suite}-{stamp}-{n}.json"
    shutil.copyfile(summary, dest)
    return dest


def load_nights(d: Path, suite: str, limit: int = NIGHTS) -> list[dict]:
    """The last ``limit`` nights of ``suite`` in ``d``, oldest first."""
    nights = []
    for p in d.glob(f"{suite}-*.json"):
        try:
            doc = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(doc, dict) and doc.get("suite") == suite and isinstance(doc.get("scenarios"), list):
            nights.append(doc)
    nights.sort(key=lambda n: str(n.get("started_at", "")))
    return nights[-limit:]
