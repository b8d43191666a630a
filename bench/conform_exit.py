"""How often ``hil conform`` ends in glibc's abort after its verdict ("FATAL: exception not rethrown", exit 134).

    .venv/bin/python bench/conform_exit.py [--runs 20] [--clock lockstep] [--duration 1]

Runs ``hil conform`` with the controller written from docs/wire.md alone
(``examples/foreign_controller/pd_controller.py``) ``--runs`` times, one after the other, and prints a table:
per exit status, how many runs and how many printed the FATAL line, and the rate of aborts. The abort comes
from a Zenoh callback thread (a daemon, since conform's runner is a daemon thread) woken while the
interpreter finalizes; ``harness.cli.main.leave`` lets such threads end first, or leaves without finalizing.
Exits 1 when any run aborted.
"""

from __future__ import annotations

import argparse
import collections
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONTROLLER = ROOT / "examples" / "foreign_controller" / "pd_controller.py"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep")
    ap.add_argument("--duration", type=float, default=1.0, help="seconds of each run")
    a = ap.parse_args()
    by_status: collections.Counter = collections.Counter()
    fatal: collections.Counter = collections.Counter()
    started = time.monotonic()
    with tempfile.TemporaryDirectory() as out:
        for i in range(a.runs):
            r = subprocess.run([sys.executable, "-m", "harness.cli.main", "conform",
                                f"{sys.executable} -I {CONTROLLER} {{connect}}", "--clock", a.clock,
                                "--duration", str(a.duration), "--out", out], capture_output=True, text=True,
                               cwd=ROOT, timeout=300)
            by_status[r.returncode] += 1
            fatal[r.returncode] += "FATAL: exception not rethrown" in r.stderr
            print(f"run {i + 1:3d}: exit {r.returncode}{'  FATAL' if 'FATAL' in r.stderr else ''}", file=sys.stderr)
    print(f"\n{a.runs} hil conform runs ({a.clock}, {a.duration:g} s each) in {time.monotonic() - started:.0f} s\n")
    print("| exit status | runs | printed FATAL |\n|---|---|---|")
    for status in sorted(by_status):
        print(f"| {status} | {by_status[status]} | {fatal[status]} |")
    aborted = by_status[134] + by_status[-6]
    print(f"\naborted: {aborted} of {a.runs} ({100 * aborted / a.runs:.0f} %)")
    return 1 if aborted else 0


if __name__ == "__main__":
    sys.exit(main())
