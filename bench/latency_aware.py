"""Latency-aware control: the paper's controller in realtime with injected latency, planning for it or not.

For the 3R arm (100 Hz) and the FR3 (200 Hz), realtime on the MuJoCo plant, injected command latency
from 0 to half a control period, 2 % of the states dropped, several seeds; the momentum Koopman MPC with
GESO as its scenario sets it, with ``delay_ms``:

- ``auto`` (the default): the latency it measures during the run (controller.blocks.latency);
- ``0``: no compensation;
- ``hand``: the injected latency, what a user who knows their network would write.

It prints the EE RMSE (median and worst over the seeds), the watchdog trips, the latency the log
measured, and the ratio to the jitter-free run with the default settings (the bar: within 2x).

    .venv/bin/python bench/latency_aware.py [--seconds 6] [--seeds 3] [--out bench/latency_aware.md]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from harness.contract import vocabulary as vocab  # noqa: E402
from harness.contract.scenario import anchor_files  # noqa: E402
from harness.log.reader import read_log  # noqa: E402
from harness.run.runner import run_scenario  # noqa: E402

ARMS = {"3R": ROOT / "scenarios/default.yaml", "FR3": ROOT / "scenarios/fr3_hypotrochoid_koopman.yaml"}
MODES = ("auto", "0", "hand")


def scenario(base: Path, tmp: Path, seconds: float, latency_ms: float, mode: str, seed: int, drops: float) -> Path:
    data = anchor_files(yaml.safe_load(base.read_text()), base.parent)
    delay = {"auto": "auto", "0": 0.0, "hand": latency_ms}[mode]
    name = f"{data['name']}-lat{latency_ms:g}-{mode}-s{seed}"
    data.update(name=name, clock="realtime", duration_s=seconds, seed=seed, checks={},
                controller={**data["controller"], "delay_ms": delay},
                jitter={"command_latency": {"constant_ms": latency_ms}, "state_drop_probability": drops})
    p = tmp / f"{name}.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def one(path: Path, out: Path) -> tuple[float, int, float]:
    """(EE RMSE m, watchdog trips, measured latency p50 ms)."""
    r = run_scenario(path, out=out)
    trips = sum(e.kind == vocab.WATCHDOG for _t, _s, e in read_log(r.log_path).events)
    return r.metrics["ee_rmse_m"], trips, r.metrics["latency_p50_ms"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--drops", type=float, default=0.02)
    ap.add_argument("--out", type=Path, help="also write the table to this markdown file")
    args = ap.parse_args()
    lines = ["| arm | injected latency (ms) | delay_ms | EE RMSE median (mm) | worst (mm) | x jitter-free | "
             "watchdog trips | measured latency p50 (ms) |", "|---|---|---|---|---|---|---|---|"]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for arm, base in ARMS.items():
            rate = yaml.safe_load(base.read_text())["control_rate_hz"]
            half = 0.5e3 / rate
            clean, _, _ = one(scenario(base, tmp, args.seconds, 0.0, "auto", 0, 0.0), tmp)
            lines.append(f"| {arm} | jitter-free | auto | {clean * 1e3:.2f} | | 1.00 | | |")
            for latency in (0.0, half / 2, half):
                for mode in MODES:
                    if mode == "hand" and latency == 0:
                        continue  # the same as 0
                    rows = [one(scenario(base, tmp, args.seconds, latency, mode, s, args.drops), tmp)
                            for s in range(args.seeds)]
                    rmse = np.array([r[0] for r in rows])
                    med = float(np.median(rmse))
                    lines.append(f"| {arm} | {latency:g} | {mode} | {med * 1e3:.2f} | {rmse.max() * 1e3:.2f} | "
                                 f"{med / clean:.2f} | {sum(r[1] for r in rows)} | "
                                 f"{np.median([r[2] for r in rows]):.2f} |")
                    print(lines[-1], file=sys.stderr, flush=True)
    table = "\n".join(lines)
    print(table)
    if args.out:
        args.out.write_text(table + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
