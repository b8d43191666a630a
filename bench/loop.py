"""Closed-loop benchmark: how fast lockstep runs, how tight the realtime round trip is.

Each figure stands beside the raw limit measured in the same run:
- lockstep speed (simulated s per wall s) of a 3R and an FR3 scenario, beside raw
  MuJoCo stepping of the same model in one process;
- realtime state->command latency p50/p99 (from the log), beside a raw Zenoh
  ping-pong between two processes with the same session settings, and the p50
  split into its parts (``latency_parts``) beside what each part's raw limit is;
- the same realtime run watched (``hil run --live``: a Foxglove client of its own
  subscribed to every channel, reading all of it) beside the unwatched one; the
  target is within 10 % (the view is off the run's path: harness.present.live).
  One realtime run's p99 swings 10-20 % from run to run on a small host, so the
  two are run ``--rounds`` times each, alternated, and compared over all their
  commands pooled.

The ping-pong runs twice: one ping every 2 ms (processes kept awake: the wire's
best) and one ping per control period (the loop's own rhythm: both
processes wake from idle for each round trip, as plant and controller do). The
bound (ping-pong + step + half a physics tick) is shown against both.

    .venv/bin/python bench/loop.py [--pings 2000] [--rounds 3]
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

from harness.contract.scenario import load_scenario  # noqa: E402
from harness.evaluate.metrics import applied_commands  # noqa: E402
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


def realtime_runs(scenario: Path, out: Path, rounds: int) -> tuple[np.ndarray, np.ndarray, dict[str, float], int, int]:
    """(every applied command's state->torque latency (ms) of ``rounds`` realtime runs unwatched, the same of
    ``rounds`` watched, the p50 of each part of the first unwatched run, states the viewer got, states in the
    watched runs' logs); the two kinds alternate, so a machine that drifts moves both."""
    plain, watched, parts, seen, n = [], [], {}, 0, 0
    for i in range(rounds):
        for kind in ("plain", "watched") if i % 2 == 0 else ("watched", "plain"):
            if kind == "plain":
                res = run_scenario(scenario, clock="realtime", out=out)
                log = read_log(res.log_path)
                parts = parts or latency_parts(log, res)
                plain.append(applied_commands(log).latency_ns / 1e6)
            else:
                log, got = watched_run(scenario, out)
                watched.append(applied_commands(log).latency_ns / 1e6)
                seen, n = seen + got, n + len(log.states)
    return np.concatenate(plain), np.concatenate(watched), parts, seen, n


def watched_run(scenario: Path, out: Path):
    """(the log, states the viewer got) of a realtime run with a live viewer connected for the whole run: a
    WebSocket client speaking the Foxglove protocol, subscribed to every channel."""
    import json
    import threading

    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    port = free_port()
    got = {"states": 0}

    def viewer() -> None:
        deadline = time.monotonic() + 60
        while True:
            try:
                ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"])
                break
            except OSError:
                if time.monotonic() > deadline:
                    return
                time.sleep(0.02)
        state_ids = set()
        try:
            for frame in ws:
                if isinstance(frame, str):
                    op = json.loads(frame)
                    if op["op"] == "advertise":
                        subs = [{"id": c["id"], "channelId": c["id"]} for c in op["channels"]]
                        state_ids |= {c["id"] for c in op["channels"] if c["topic"] == "/hil/state"}
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                elif frame[0] == 1 and int.from_bytes(frame[1:5], "little") in state_ids:
                    got["states"] += 1
        except ConnectionClosed:
            pass

    t = threading.Thread(target=viewer, daemon=True)
    t.start()
    res = run_scenario(scenario, clock="realtime", out=out, live=("127.0.0.1", port))
    t.join(10)
    return read_log(res.log_path), got["states"]


def latency_parts(log, res) -> dict[str, float]:
    """Where a realtime run's latency went, each part's median over the run, ms.

    - ``to_controller``: the state's stamp (its sampling) to the controller taking it up (the command's
      realtime stamp is taken then, before the step): the plant's publish, one way on Zenoh, the MAC check;
    - ``step``: the controller's step on the logged states, timed here in one process;
    - ``back``: the rest, to the torque in force: the command's encoding and MAC, one way back, and the
      plant taking it up (it splits its physics step where a command takes effect, plant_sim.process.integrate,
      so no wait for a tick);
    - ``tick``: half the physics period, what the bound allows for a plant that applies commands only between
      fixed steps."""
    from controller.factory import make_controller
    from controller.process import respond
    from harness.contract import wire
    from harness.model.reference import compute_reference

    sc = res.scenario
    st_stamp = {int(s): int(t) for s, t in zip(log.states.seq, log.states.stamp_ns)}
    cmd_stamp = {int(s): int(t) for s, t in zip(log.commands.state_seq, log.commands.stamp_ns)}
    to_ctrl = [cmd_stamp[k] - st_stamp[k] for k in cmd_stamp if k in st_stamp]
    ap = applied_commands(log)
    back = [at - cmd_stamp[int(k)] for k, at in zip(ap.state_seq, ap.at_ns) if int(k) in cmd_stamp]
    ref = compute_reference(sc)
    ctrl = make_controller(sc.controller, load_robot(sc.robot), dt=1 / sc.control_rate_hz, seed=sc.seed, ref=ref)
    steps = []
    for i in range(len(log.states)):
        msg = wire.JointState(int(log.states.stamp_ns[i]), log.states.names, log.states.q[i], log.states.dq[i],
                              log.states.effort[i])
        t0 = time.perf_counter_ns()
        respond(ctrl, ref, int(log.states.seq[i]), msg, 0)
        steps.append(time.perf_counter_ns() - t0)
    step = float(np.median(steps)) / 1e6
    return {"to_controller": float(np.median(to_ctrl)) / 1e6, "step": step,
            "back": float(np.median(back)) / 1e6 - step, "tick": 0.5e3 / sc.physics_rate_hz}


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


def zenoh_ping_pong(pings: int, every_s: float = 0.002) -> np.ndarray:
    """Round-trip times (ms) of a JointState-sized payload between two processes, one ping per ``every_s``."""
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
            time.sleep(max(every_s - (time.perf_counter_ns() - t0) / 1e9, 0.0))  # a rhythm, not a flood
        return np.array(rtts)
    finally:
        echo.kill()
        echo.wait()
        sub.undeclare()
        s.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pings", type=int, default=2000)
    ap.add_argument("--rounds", type=int, default=3, help="realtime runs of each scenario unwatched, and watched")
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
        rtt50 = float(np.percentile(rtt, 50))
        for label, path in scen.items():
            rate = load_scenario(path).control_rate_hz
            paced50 = float(np.percentile(zenoh_ping_pong(max(args.pings // 4, 100), 1.0 / rate), 50))
            rows.append((f"Zenoh ping-pong RTT p50, one per {label}'s period / every 2 ms (ms)", f"{paced50:8.3f}",
                         f"{rtt50:10.3f}", f"{paced50 / rtt50:8.2f}", f"{1e3 / rate:g} ms period"))
            plain, watched, parts, seen, n = realtime_runs(path, out, args.rounds)
            p50, p99 = (float(np.percentile(plain, q)) for q in (50, 99))
            rows.append((f"realtime {label} state->command p50 (ms)", f"{p50:8.3f}", f"{rtt50:10.3f}",
                         f"{p50 / rtt50:8.2f}", "raw: Zenoh ping-pong RTT"))
            rows.append((f"realtime {label} state->command p99 (ms)", f"{p99:8.3f}", f"{np.percentile(rtt, 99):10.3f}",
                         f"{p99 / np.percentile(rtt, 99):8.2f}", "raw: Zenoh ping-pong RTT"))
            for what, r50 in (("ping-pong every 2 ms", rtt50), ("ping-pong every period", paced50)):
                bound = r50 + parts["step"] + parts["tick"]
                rows.append((f"realtime {label} p50 vs {what} + step + half a tick (ms)", f"{p50:8.3f}",
                             f"{bound:10.3f}", f"{p50 / bound:8.2f}",
                             f"step {parts['step']:.3f}, half tick {parts['tick']:.3f}"))
            for q, plain_q in ((50, p50), (99, p99)):
                watched_q = float(np.percentile(watched, q))
                rows.append((f"realtime {label} state->command p{q} with a live viewer (ms)", f"{watched_q:8.3f}",
                             f"{plain_q:10.3f}", f"{watched_q / plain_q:8.2f}",
                             f"raw: the same without a viewer; {args.rounds} runs each; target <= 1.10; "
                             f"viewer got {seen} of {n} states"))
            rows.append((f"realtime {label} state -> controller p50 (ms)", f"{parts['to_controller']:8.3f}",
                         f"{rtt50 / 2:10.3f}", f"{parts['to_controller'] / (rtt50 / 2):8.2f}", "raw: half the RTT"))
            rows.append((f"realtime {label} command -> in force p50 (ms)", f"{parts['back']:8.3f}",
                         f"{rtt50 / 2 + parts['tick']:10.3f}", f"{parts['back'] / (rtt50 / 2 + parts['tick']):8.2f}",
                         "raw: half the RTT + half a physics tick"))
    print("| measure | harness | raw limit | ratio | note |")
    print("|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(x.strip() for x in r) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
