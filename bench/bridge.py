"""FR3 bridge timing against franka-sim: loop period, command success rate, wire round trip.

    .venv/bin/python bench/bridge.py [--seconds 60] [--hog] [--out bench/out/bridge.json]

In one emulator session, one after the other:
1. a bare pylibfranka torque loop that only holds (zero torque: the FCI compensates gravity),
   the floor of what a Python 1 kHz loop gets on this machine; in its own process at the bridge's
   priority (fr3_bridge.priority), so that both loops compete for the CPU on the same terms;
2. the bridge running the FR3 hypotrochoid with the computed-torque controller through the
   runner (``--plant fr3``), its loop period and success rate from its final status, the round
   trip (state sampled -> controller -> command in force at the bridge) from the log's latency.
``--hog`` then does both again with a CPU hog on every core (one ``while True: pass`` process per
core, normal priority) and prints the loaded figures beside the quiet ones. The emulator stands for the
arm's own controller, which a busy PC does not slow down: it gets the bridge's priority (SCHED_FIFO where
allowed, fr3_bridge.priority; else it is the emulator that stalls, for up to seconds, and both loops
measure that). The targets:
bridge compute p99 <= 0.15 ms, period p99 <= 1.15x the bare loop's, success rate min >= 0.95.
Needs the emulator's venv (``make fr3-emulator-env``). Prints the JSON, then a table of the targets per
condition; exits 1, saying why, when a closed loop did not run to its end (its figures would cover only the
cycles before the stop).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fr3_bridge.emulator_process import Emulator  # noqa: E402
from harness.contract import vocabulary as vocab  # noqa: E402
from harness.log.reader import read_log  # noqa: E402
from harness.run.runner import run_scenario  # noqa: E402


def bare_loop(ip: str, seconds: float) -> dict:
    """In a child process at the bridge's priority; see bare_loop_here."""
    out = subprocess.run([sys.executable, __file__, "--bare-loop", ip, str(seconds)], capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout)


def bare_loop_here(ip: str, seconds: float) -> dict:
    import pylibfranka as pf

    from fr3_bridge.priority import raise_priority

    raise_priority()

    robot = pf.Robot(ip, pf.RealtimeConfig.kIgnore)
    ctl = robot.start_torque_control()
    periods, success = [], []
    last = None
    t_end = time.perf_counter() + seconds
    while True:
        st, _ = ctl.readOnce()
        now = time.perf_counter()
        if last is not None:
            periods.append(now - last)
            success.append(st.control_command_success_rate)
        last = now
        cmd = pf.Torques([0.0] * 7)
        done = now >= t_end
        cmd.motion_finished = done
        ctl.writeOnce(cmd)
        if done:
            break
    del robot
    p = np.asarray(periods) * 1e3
    return {"cycles": len(p), "period_p50_ms": float(np.percentile(p, 50)), "period_p99_ms": float(np.percentile(p, 99)),
            "period_max_ms": float(p.max()), "success_rate_mean": float(np.mean(success)),
            "success_rate_min": float(np.min(success))}


def bridge_run(ip: str, seconds: float, out: Path) -> dict:
    data = yaml.safe_load((ROOT / "scenarios" / "fr3_hypotrochoid.yaml").read_text())
    data.update(name="bench_bridge", duration_s=seconds, watchdog_ms=1000)  # timing, not a watchdog test
    out.mkdir(parents=True, exist_ok=True)
    sc = out / "bench_bridge.yaml"
    sc.write_text(yaml.safe_dump(data))
    r = run_scenario(sc, plant="fr3", robot_ip=ip, out=out)
    log = read_log(r.log_path)
    end = [s for _t, _q, s in log.statuses if s.node == "plant" and s.state in (vocab.FINISHED, vocab.ABORTED)]
    summary = json.loads(end[-1].detail) if end else {}
    keys = ("period_p50_ms", "period_p99_ms", "period_max_ms", "compute_p99_ms", "success_rate_mean", "success_rate_min",
            "rate_limited_cycles", "run_cycles", "stop_reason", "sections_us", "state_raw_overruns")
    return {"outcome": r.outcome, **{k: summary.get(k) for k in keys},
            "round_trip_p50_ms": r.metrics.get("latency_p50_ms"), "round_trip_p99_ms": r.metrics.get("latency_p99_ms"),
            "ee_rmse_m": r.metrics.get("ee_rmse_m"), "log": str(r.log_path)}


def measure(ip: str, seconds: float, out: Path) -> dict:
    bare = bare_loop(ip, seconds)
    bridge = bridge_run(ip, seconds, out)
    return {"bare_loop": bare, "bridge": bridge,
            "period_p50_ratio": (bridge["period_p50_ms"] or float("nan")) / bare["period_p50_ms"],
            "period_p99_ratio": (bridge["period_p99_ms"] or float("nan")) / bare["period_p99_ms"]}


def hogs() -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(os.cpu_count() or 1)]


TARGETS = {"compute p99 (ms)": ("<= 0.15", lambda r: r["bridge"]["compute_p99_ms"], lambda v: v <= 0.15),
           "period p99 bridge / bare": ("<= 1.15", lambda r: r["period_p99_ratio"], lambda v: v <= 1.15),
           "success rate min, bridge": (">= 0.95", lambda r: r["bridge"]["success_rate_min"], lambda v: v >= 0.95)}


def aborted(r: dict, seconds: float) -> str:
    """Why this condition's closed loop does not count ('' when it ran to the end): its figures then cover only
    the cycles before the stop, and a starved run looks quicker than it was."""
    b = r["bridge"]
    if b["outcome"] == vocab.FINISHED:
        return ""
    ran = (b.get("run_cycles") or 0) / 1000.0
    return (f"the bridge's closed loop {b['outcome']} after {ran:.1f} of {seconds:g} s "
            f"({b.get('stop_reason') or 'no stop reason in its final status'})")


def table(res: dict) -> list[str]:
    conds = [("quiet", res)] + ([("hog", res["hog"])] if "hog" in res else [])
    rows = ["| figure | target | " + " | ".join(c for c, _ in conds) + " |", "|---|---|" + "---|" * len(conds)]
    for name, (target, get, ok) in TARGETS.items():
        cells = []
        for _c, r in conds:
            v = get(r)
            good = v is not None and not math.isnan(v) and ok(v)
            cells.append("-" if v is None else f"{v:.3f} {'ok' if good else 'MISSED'}")
        rows.append(f"| {name} | {target} | " + " | ".join(cells) + " |")
    rows.append("| period p99 bridge, bare (ms) | | " + " | ".join(
        f"{r['bridge']['period_p99_ms'] or float('nan'):.3f}, {r['bare_loop']['period_p99_ms']:.3f}" for _c, r in conds)
        + " |")
    rows.append("| success rate min, bare loop | | " + " | ".join(
        f"{r['bare_loop']['success_rate_min']:.3f}" for _c, r in conds) + " |")
    rows.append("| outcome, EE RMSE | | " + " | ".join(
        f"{r['bridge']['outcome']}, {(r['bridge']['ee_rmse_m'] or float('nan')) * 1e3:.1f} mm" for _c, r in conds) + " |")
    return rows


def main() -> int:
    if sys.argv[1:2] == ["--bare-loop"]:
        print(json.dumps(bare_loop_here(sys.argv[2], float(sys.argv[3]))))
        return 0
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--hog", action="store_true", help="also measure with a CPU hog on every core")
    p.add_argument("--out", type=Path, help="write the figures here as JSON")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        # lost cycles are counted (success rate) but do not abort: a stall must show in the figures, not end them
        emu = Emulator(Path(tmp) / "franka-sim.log", comm_constraints=False, fifo=True)
        try:
            res = {"seconds": args.seconds, "emulator_priority": emu.priority,
                   **measure(emu.ip, args.seconds, Path(tmp) / "quiet")}
            if args.hog:
                procs = hogs()
                try:
                    res["hog"] = measure(emu.ip, args.seconds, Path(tmp) / "hog")
                finally:
                    for h in procs:
                        h.kill()  # ours, by handle
                        h.wait()
        finally:
            emu.stop()
    print(json.dumps(res, indent=2))
    print("\n".join(table(res)))
    if args.out:
        args.out.write_text(json.dumps(res, indent=2))
    why = [f"{c}: {w}" for c, w in (("quiet", aborted(res, args.seconds)),
                                    ("hog", aborted(res["hog"], args.seconds) if "hog" in res else "")) if w]
    if why:
        cpus = len(os.sched_getaffinity(0))
        print("\nNOT A MEASUREMENT: " + "; ".join(why) + ". Its figures cover only the cycles before the stop. "
              f"The emulator ran at {emu.priority} on {cpus} CPU(s); with fewer than 4 its real-time threads can starve "
              "the controller and the runner (bench/bridge.md).", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
