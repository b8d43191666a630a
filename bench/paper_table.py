"""The paper's closed-loop table, reproduced: every cell of scenarios/paper/ run in lockstep.

    .venv/bin/python bench/paper_table.py [--jobs 2] [--only 3r] [--out bench/out/paper]

Prints a markdown table of end-effector RMSE beside the paper's "proposed" and
NLK numbers (docs/paper.md, section 3) and copies each cell's plot to OUT/<cell>.png.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

# the paper (docs/paper.md, section 3), end-effector RMSE (m): (proposed, NLK)
PAPER = {
    ("3r", "hypotrochoid", "d0"): (0.0028, 0.0138), ("3r", "hypotrochoid", "d1"): (0.0029, 0.3507),
    ("3r", "hypotrochoid", "d2"): (0.0045, 1.3218), ("3r", "hypotrochoid", "d3"): (0.0034, 0.4573),
    ("3r", "petal", "d0"): (0.0021, 0.0175), ("3r", "petal", "d1"): (0.0024, 0.892),
    ("3r", "petal", "d2"): (0.0040, 3.405), ("3r", "petal", "d3"): (0.0034, 0.9810),
    ("3r", "helix", "d0"): (0.0043, 0.1164), ("3r", "helix", "d1"): (0.0048, 2.4147),
    ("3r", "helix", "d2"): (0.0079, 6.9205), ("3r", "helix", "d3"): (0.0038, 1.568),
    # FR3 hardware: without / with disturbance
    ("fr3", "hypotrochoid", "d0"): (0.035, 0.091), ("fr3", "hypotrochoid", "d3"): (0.024, 0.077),
    ("fr3", "tricuspid", "d0"): (0.019, 0.048), ("fr3", "tricuspid", "d3"): (0.011, 0.043),
}


def _run(path: str, out: str) -> tuple[str, float, str]:
    from harness.run.runner import run_scenario

    r = run_scenario(path, out=out)
    return Path(path).stem, r.metrics.get("ee_rmse_m", float("nan")), str(r.plot_path or "")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--only", help="cells whose name starts with this (e.g. 3r, fr3, 3r_helix)")
    ap.add_argument("--out", type=Path, default=ROOT / "bench/out/paper")
    args = ap.parse_args()
    cells = sorted((ROOT / "scenarios/paper").glob("*.yaml"))
    if args.only:
        cells = [c for c in cells if c.stem.startswith(args.only)]
    args.out.mkdir(parents=True, exist_ok=True)
    runs = args.out / "runs"
    t0 = time.time()
    results: dict[str, float] = {}
    with ProcessPoolExecutor(args.jobs) as pool:
        futures = [pool.submit(_run, str(c), str(runs)) for c in cells]
        for i, f in enumerate(futures, 1):
            name, rmse, png = f.result()
            results[name] = rmse
            if png:
                shutil.copy(png, args.out / f"{name}.png")
            print(f"[{i}/{len(cells)}] {name}: {rmse * 1e3:.2f} mm ({time.time() - t0:.0f} s)", file=sys.stderr)
    print("| robot | path | dist | momentum (ours) | paper proposed | NLK (ours) | paper NLK | ours <= paper |")
    print("|---|---|---|---|---|---|---|---|")
    wins = total = 0
    for (robot, path, d), (p_prop, p_nlk) in PAPER.items():
        mom = results.get(f"{robot}_{path}_{d}_momentum")
        nlk = results.get(f"{robot}_{path}_{d}_nlk")
        if mom is None and nlk is None:
            continue
        ok = mom is not None and mom <= p_prop
        wins += ok
        total += 1
        fmt = lambda v: "-" if v is None else f"{v:.4f}"  # noqa: E731
        print(f"| {robot} | {path} | {d} | {fmt(mom)} | {p_prop:.4f} | {fmt(nlk)} | {p_nlk:.4f} | {'yes' if ok else 'NO'} |")
    print(f"\nmomentum at or below the paper's proposed RMSE in {wins} of {total} cells")
    return 0


if __name__ == "__main__":
    sys.exit(main())
