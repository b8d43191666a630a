"""A suite's nights: ``hil suite --history DIR`` keeps each night's summary.json as ``DIR/<suite>-<stamp>.json``,
and the report plots each scenario's key metrics over the last ``NIGHTS`` of them, shows its pass rate per
night, and marks it FLAKY (``flaky``) when its repeats disagreed or its verdict flipped with nothing of its
own changed: each entry records digests of its scenario file and of its baseline entry for that.

Plain copies of summary.json, so a night is readable without this code, and a folder of them can be
pruned, archived or merged by hand; a file that does not parse is left out of the plots, not fatal.
"""

from __future__ import annotations

import datetime as _dt
import json
import shutil
from pathlib import Path

from harness.contract.errors import SuiteError
from harness.evaluate.verdict import FAIL, PASS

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


def _entry(night: dict, sid: str) -> dict | None:
    return next((s for s in night.get("scenarios", []) if isinstance(s, dict) and s.get("id") == sid), None)


def pass_rate(s: dict) -> tuple[int, int]:
    """(passed, runs) of one night's scenario entry: its repeats', or 1/1 or 0/1 for a single run (a run the
    harness could not make counts as a run that did not pass)."""
    rep = s.get("repeat")
    if isinstance(rep, dict) and isinstance(rep.get("runs"), int) and isinstance(rep.get("passes"), int):
        return rep["passes"], rep["runs"]
    return int(s.get("verdict") == PASS), 1


def pass_rates(nights: list[dict], sid: str) -> list[tuple[str, int, int] | None]:
    """Per night, oldest first: (started_at, passed, runs) of scenario ``sid``, None for a night without it."""
    out: list[tuple[str, int, int] | None] = []
    for n in nights:
        s = _entry(n, sid)
        out.append(None if s is None else (str(n.get("started_at", "")), *pass_rate(s)))
    return out


JUDGED = (PASS, FAIL)  # an error is the harness's night, not the scenario's verdict


def _unchanged(a: dict, b: dict) -> bool:
    """Two nights' entries of one scenario with the same file (and overrides) and the same baseline entry."""
    return (bool(a.get("scenario_digest")) and a.get("scenario_digest") == b.get("scenario_digest")
            and "baseline_entry_digest" in a and a.get("baseline_entry_digest") == b.get("baseline_entry_digest"))


def flaky(nights: list[dict], sid: str) -> str:
    """Why scenario ``sid`` is FLAKY over ``nights`` (oldest first, tonight last), or "" when it is not: its
    repeats disagreed on a night (some passed, some not, or one seed's lockstep runs differed), or its verdict
    changed from one night to the next with the same scenario file (and suite overrides) and the same baseline
    entry, both recorded as digests. A night without the digests (an older history) changes nothing."""
    last = nights[-1] if nights else {}
    for n in reversed(nights):  # tonight's repeats first
        s = _entry(n, sid)
        rep = s.get("repeat") if s else None
        if isinstance(rep, dict) and rep.get("runs"):
            passes, runs = pass_rate(s)
            when = "tonight" if n is last else f"on {n.get('started_at', '?')}"
            if 0 < passes < runs:
                return f"its repeats disagree {when}: {passes} of {runs} passed"
            if rep.get("identical") is False:
                return f"its lockstep repeats of one seed differ {when} ({', '.join(rep.get('differing') or [])})"
    seen = [(n, s) for n in nights if (s := _entry(n, sid)) is not None and s.get("verdict") in JUDGED]
    for (n0, a), (n1, b) in zip(seen, seen[1:]):
        if a["verdict"] != b["verdict"] and _unchanged(a, b):
            return (f"its verdict changed from {a['verdict']} ({n0.get('started_at', '?')}) to {b['verdict']} "
                    f"({n1.get('started_at', '?')}) with the same scenario file and baseline entry")
    return ""
