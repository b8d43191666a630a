"""Closed-loop benchmark: how fast lockstep runs, how tight the realtime round trip is.

Each figure stands beside the raw limit measured in the same run:
- lockstep speed (simulated s per wall s) of a 3R and an FR3 scenario, beside raw
  MuJoCo stepping of the same model in one process;
- realtime state->command latency p50/p99 (from the log), beside a raw Zenoh
  ping-pong between two processes with the same session settings.

    .venv/bin/python bench/loop.py [--duration 10] [--pings 2000]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from harness.log.reader import read_log  # noqa: E402
from harness.model.robots import load_robot, mujoco_model  # noqa: E402
from harness.run.runner import run_scenario  # noqa: E402
from harness.transport.session import free_port, open_session  # noqa: E402


def raw_mujoco_speed(robot_name: str, seconds: float = 2.0) -> float:
    m = mujoco_model(load_robot(robot_name))
    d = mujoco.MjData(m)
    d.qpos[:] = load_robot(robot_name).q_home
    n = int(seconds / m.opt.timestep)
    t0 = time.perf_counter()
    for _ in range(n):
        mujoco.mj_step(m, d)
    return n * m.opt.timestep / (time.perf_counter() - t0)


def lockstep_speed(scenario: Path, out: Path) -> tuple[float, float]:
    """(simulated s per wall s over the running phase, whole command wall time)."""
    t0 = time.perf_counter()
    res = run_scenario(scenario, clock="lockstep", out=out)
    total = time.perf_counter() - t0
    log = read_log(res.log_path)
    wall = (log.states.log_time_ns[-1] - log.states.log_time_ns[0]) / 1e9
    sim = (log.states.stamp_ns[-1] - log.states.stamp_ns[0]) / 1e9
    return sim / wall, total


def realtime_latency(scenario: Path, out: Path) -> tuple[float, float]:
    res = run_scenario(scenario, clock="realtime", out=out)
    return res.metrics["latency_p50_ms"], res.metrics["latency_p99_ms"]


ECHO = """
import sys, time
sys.path.insert(0, {root!r})
from harness.transport.session import open_session
s = open_session({port})
pub = s.declare_publisher("bench/pong", express=True)
sub = s.declare_subscriber("bench/ping", lambda smp: pub.put(smp.payload.to_bytes()))
time.sleep({life})
s.close()
"""


def zenoh_ping_pong(pings: int) -> np.ndarray:
    """Round-trip times (ms) of a JointState-sized payload between two processes."""
    import queue

    port = free_port()
    s = open_session(port, hub=True)
    pongs: queue.SimpleQueue = queue.SimpleQueue()
    sub = s.declare_subscriber("bench/pong", lambda smp: pongs.put(time.perf_counter_ns()))
    pub = s.declare_publisher("bench/ping", express=True)
    echo = subprocess.Popen([sys.executable, "-c", ECHO.format(root=str(ROOT), port=port, life=pings * 0.01 + 20)])
    try:
        payload = bytes(200)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:  # wait for the echo to be linked
            pub.put(payload)
            try:
                pongs.get(timeout=0.1)
                break
            except queue.Empty:
                continue
        while not pongs.empty():
            pongs.get()
        rtts = []
        for _ in range(pings):
            t0 = time.perf_counter_ns()
            pub.put(payload)
            t1 = pongs.get(timeout=5)
            rtts.append((t1 - t0) / 1e6)
            time.sleep(0.002)  # like a control loop, not a flood
        return np.array(rtts)
    finally:
        echo.kill()
        echo.wait()
        sub.undeclare()
        s.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pings", type=int, default=2000)
    args = ap.parse_args()
    scen = {"3R": ROOT / "scenarios/bench/3r_lockstep.yaml", "FR3": ROOT / "scenarios/bench/fr3_lockstep.yaml"}
    robots = {"3R": "serial_3r", "FR3": "fr3"}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        for label, path in scen.items():
            speed, total = lockstep_speed(path, out)
            raw = raw_mujoco_speed(robots[label])
            rows.append((f"lockstep {label} (sim s / wall s)", f"{speed:8.1f}", f"{raw:10.1f}", f"{speed / raw:8.4f}",
                         f"whole `hil run` {total:.1f} s"))
        rtt = zenoh_ping_pong(args.pings)
        for label, path in scen.items():
            p50, p99 = realtime_latency(path, out)
            rows.append((f"realtime {label} state->command p50 (ms)", f"{p50:8.3f}", f"{np.percentile(rtt, 50):10.3f}",
                         f"{p50 / np.percentile(rtt, 50):8.2f}", "raw: Zenoh ping-pong RTT"))
            rows.append((f"realtime {label} state->command p99 (ms)", f"{p99:8.3f}", f"{np.percentile(rtt, 99):10.3f}",
                         f"{p99 / np.percentile(rtt, 99):8.2f}", "raw: Zenoh ping-pong RTT"))
    print("| measure | harness | raw limit | ratio | note |")
    print("|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(x.strip() for x in r) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
