"""hil search on many workers: the wall time of one budget-32 search, point by point and in parallel.

    .venv/bin/python bench/search.py [--budget 32] [--seed 0] [--out bench/out/search]

The search: computed torque over 1 s of lockstep, held to a 1 mm EE RMSE, with its command latency varied in
0..60 ms (it fails from ~32 ms). Four ways, one after the other, the same seed and budget:

- serial: ``hil search`` as it is without flags, each point ``run_scenario`` in this process (cold starts);
- ``--jobs 1``: one worker slot of the suite's executor (warm starts from the fork server), no run ahead;
- ``--jobs 2``: two slots, the second running the point hypothesis will ask next;
- ``--cluster``: a local Dask scheduler with two ``hil worker`` (one thread each).

Every way must come to the same search: the same points in the same order, the same verdicts and the same
worst point (checked: a mismatch fails the bench). Ends with ``search speed-up: --jobs 2 / serial = R x``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from harness.run.search import SearchResult, search  # noqa: E402
from harness.transport.session import free_port  # noqa: E402

FIELD = "jitter.command_latency.constant_ms"


def scenario(out: Path) -> Path:
    data = yaml.safe_load((ROOT / "scenarios/computed_torque.yaml").read_text())
    data.update(name="ct", duration_s=1.0, checks={"ee_rmse_max_m": 0.001})
    p = out / "ct.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def _wait_for(pred, what: str, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise SystemExit(f"{what} within {timeout:.0f} s: no")
        time.sleep(0.1)


@contextlib.contextmanager
def local_dask(out: Path, workers: int) -> Iterator[str]:
    """A Dask scheduler on loopback and ``workers`` hil workers (one thread each); its address."""
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs: list[subprocess.Popen] = []
    try:
        with open(out / "scheduler.log", "wb") as log:
            procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host",
                                           "127.0.0.1", "--port", str(port), "--no-dashboard"], stdout=log,
                                          stderr=subprocess.STDOUT))

        def listening() -> bool:
            with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return True
            return False

        _wait_for(listening, "the scheduler listening")
        for i in range(workers):
            log_path = out / f"worker-{i}.log"
            with open(log_path, "wb") as log:
                procs.append(subprocess.Popen([sys.executable, "-m", "harness.cli.main", "worker", "--scheduler",
                                               address, "--name", f"w{i}"], stdout=log, stderr=subprocess.STDOUT,
                                              env={**os.environ, "PYTHONPATH": str(ROOT)}))
            _wait_for(lambda p=log_path: b"Registered to" in p.read_bytes(), f"worker {i} registered")
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def one(sc: Path, out: Path, budget: int, seed: int, **how) -> tuple[float, SearchResult]:
    t0 = time.perf_counter()
    res = search(sc, [f"{FIELD}=0:60"], budget=budget, out=out, seed=seed, **how)
    return time.perf_counter() - t0, res


def shape(res: SearchResult) -> tuple:
    """What must be the same every way: the points in order with their verdicts and first failed check, the worst."""
    return ([(p.values, p.verdict, p.why) for p in res.points], res.worst.values if res.worst else None)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--budget", type=int, default=32)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "bench/out/search")
    args = ap.parse_args()
    shutil.rmtree(args.out, ignore_errors=True)
    args.out.mkdir(parents=True)
    sc = scenario(args.out)
    runs: list[tuple[str, float, SearchResult]] = []
    for label, how in (("serial (in this process, cold starts)", {}), ("--jobs 1 (one worker slot, warm)", {"jobs": 1}),
                       ("--jobs 2", {"jobs": 2})):
        wall, res = one(sc, args.out / label.split(" (")[0].strip("-").replace(" ", ""), args.budget, args.seed, **how)
        print(f"{label}: {wall:.1f} s", file=sys.stderr)
        runs.append((label, wall, res))
    from harness.run.cluster import ClusterRun

    with local_dask(args.out, 2) as address:
        wall, res = one(sc, args.out / "cluster", args.budget, args.seed, cluster=ClusterRun(address))
        print(f"--cluster: {wall:.1f} s", file=sys.stderr)
        runs.append(("--cluster, two local Dask workers", wall, res))
    ref = shape(runs[0][2])
    differ = [label for label, _w, res in runs if shape(res) != ref]
    if differ:
        print(f"not the same search as the serial one: {', '.join(differ)}", file=sys.stderr)
        return 1
    serial = runs[0][1]
    worst = runs[0][2].worst
    print(f"budget {args.budget}, hypothesis seed {args.seed}: {len(runs[0][2].points)} points asked, worst "
          f"{FIELD}={worst.values[FIELD] if worst else '-'} every way")
    print("| way | wall s | runs made (asked + ahead) | mean wall s per point | speed-up vs serial |")
    print("|---|---|---|---|---|")
    for label, wall, res in runs:
        per = sum(p.wall_s for p in res.points) / max(1, len(res.points))  # two at once on two cores: each slower
        print(f"| {label} | {wall:.1f} | {len(res.points)} + {len(res.speculative)} | {per:.2f} | {serial / wall:.2f} |")
    jobs2 = next(w for label, w, _r in runs if label == "--jobs 2")
    print(f"search speed-up: --jobs 2 / serial = {serial / jobs2:.2f} x (target >= 1.7)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
