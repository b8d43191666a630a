"""Nightly throughput, cold and warm in one run, and lockstep speed beside raw MuJoCo.

    .venv/bin/python bench/suite.py [--suite scenarios/nightly.yaml] [--jobs 2] [--out bench/out/suite]

- "old" in the table: ``hil suite --cold``, a fresh worker process per scenario whose plant and
  controller start cold (``python -m``); "new": the default, one long-lived worker per job slot whose runs
  fork their processes from a warm server (harness.run.warm). Same suite, same jobs, one after the other;
  the verdicts and, in lockstep, the metrics must be the same (checked: a mismatch fails the bench).
- lockstep speed (simulated s per wall s while the states flow, from the log's receive times) of the 3R
  default scenario (the paper's controller) and of the computed-torque one, beside raw MuJoCo stepping of
  the same arm in one process (mj_step, no Python between steps).

Beside the throughput, the whole machine's busy CPU seconds per scenario each way (/proc/stat; Linux): on a
machine shared with others it moves less than wall time. Ends with ``suite throughput: new/old = R x``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from loop import lockstep_speed, raw_mujoco_speed  # noqa: E402

from harness.run.executor import run_suite  # noqa: E402


def busy_cpu_s() -> float:
    """CPU seconds the whole machine has spent busy (not idle, not waiting for I/O) since boot: a suite's
    cost that moves less than its wall time on a machine shared with others."""
    fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    return (sum(fields) - fields[3] - fields[4]) / os.sysconf("SC_CLK_TCK")


def throughput(suite: Path, jobs: int, out: Path, cold: bool) -> tuple[float, float, dict]:
    """(wall s, the machine's busy CPU s, id -> (verdict, metrics))"""
    t0, c0 = time.perf_counter(), busy_cpu_s()
    res = run_suite(suite, jobs=jobs, out=out, cold=cold, live=False)
    wall, cpu = time.perf_counter() - t0, busy_cpu_s() - c0
    return wall, cpu, {r.id: (r.verdict, r.metrics) for r in res.results}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", type=Path, default=ROOT / "scenarios/nightly.yaml")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "bench/out/suite")
    ap.add_argument("--skip-suite", action="store_true", help="lockstep speed only")
    args = ap.parse_args()
    shutil.rmtree(args.out, ignore_errors=True)
    rows: list[tuple[str, str, str, str, str]] = []
    ratio = None
    if not args.skip_suite:
        old_s, old_cpu, old = throughput(args.suite, args.jobs, args.out / "old", cold=True)
        print(f"old way: {len(old)} scenarios in {old_s:.1f} s", file=sys.stderr)
        new_s, new_cpu, new = throughput(args.suite, args.jobs, args.out / "new", cold=False)
        print(f"new way: {len(new)} scenarios in {new_s:.1f} s", file=sys.stderr)
        differ = [k for k in old if old[k] != new.get(k)]
        if differ or set(old) != set(new):
            print(f"the two ways disagree on {differ or sorted(set(old) ^ set(new))}", file=sys.stderr)
            return 1
        n = len(old)
        ratio = old_s / new_s
        rows.append((f"nightly, {n} scenarios, --jobs {args.jobs} (scenarios / min)", f"{60 * n / old_s:.1f}",
                     f"{60 * n / new_s:.1f}", f"{ratio:.2f}", "old: --cold; new: default (warm); same verdicts, metrics"))
        rows.append(("the same, machine CPU s per scenario (all processes)", f"{old_cpu / n:.2f}", f"{new_cpu / n:.2f}",
                     f"{old_cpu / new_cpu:.2f}", "busy time from /proc/stat: moves less than wall time on a shared box"))
    raw = raw_mujoco_speed("serial_3r")
    for label, scen in (("3R default (Koopman MPC)", "default.yaml"), ("3R computed torque", "computed_torque.yaml")):
        speed, total = lockstep_speed(ROOT / "scenarios" / scen, args.out / "lockstep")
        rows.append((f"lockstep {label} (sim s / wall s)", f"{raw:.0f} raw", f"{speed:.1f}", f"{speed / raw:.4f}",
                     f"whole hil run {total:.1f} s; raw: mj_step in one process"))
    print("| measure | old / raw | new | ratio | note |")
    print("|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(r) + " |")
    if ratio is not None:
        print(f"\nsuite throughput: new/old = {ratio:.2f} x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
