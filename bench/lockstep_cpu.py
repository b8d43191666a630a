"""Where a lockstep control step's CPU goes: each process of a run, per step, beside the wire's own cost.

Runs a lockstep scenario (default: scenarios/default.yaml stretched to 200 s, so the run is well under way
while it is measured) with ``hil run``, reads the CPU time (user, system) of the plant, the controller and
the runner (which holds the recorder) from /proc over a window in the middle of the run, and divides by the
control steps whose states the log received in that window. Beside it, in the same run, the raw limits:

- a Zenoh ping-pong between two processes with the run's session settings (round trip and the CPU both
  processes spend per round trip): one lockstep step needs at least one such round trip, state out, command
  back;
- the same ping-pong over a Unix socketpair, blocking reads: what a round trip costs without Zenoh;
- the work a step cannot do without, measured in this process on the run's own logged states and commands:
  the controller's step (its ``step`` on each state and reference) and the plant's physics of one control
  period (the substeps, fused into one MuJoCo call where the plant fuses them);
- the floor as one exchange: the last two done as a lockstep run does them, in one Zenoh ping-pong between
  two processes (physics, ping, the controller's step, pong) and none of the run's bookkeeping.

The floor of a lockstep step is one Zenoh round trip's CPU plus the controller's step plus the physics: the
last lines give the run's CPU per step as a multiple of that sum, and of the same done as one exchange (each
part run on waking from a wait for the other process, as in a run: on a machine whose caches and clocks cool
while a process waits, dearer than in a loop).

    .venv/bin/python bench/lockstep_cpu.py [--scenario FILE] [--seconds 200] [--window 3] [--pings 2000]

Linux only (/proc).
"""

from __future__ import annotations

import argparse
import os
import resource
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from loop import ECHO  # noqa: E402

from controller.factory import make_controller  # noqa: E402
from harness.contract.scenario import anchor_files, load_scenario  # noqa: E402
from harness.model.reference import compute_reference  # noqa: E402
from harness.model.robots import load_robot  # noqa: E402
from plant_sim.physics import ArmPhysics  # noqa: E402
from harness.log.reader import read_log  # noqa: E402
from harness.transport.session import free_port, open_session  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")

def cpu_s(pid: int) -> tuple[float, float]:
    """(user, system) CPU seconds of a process so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[11]) / TICK, int(fields[12]) / TICK


def child_pid(parent: int, module: str, timeout_s: float = 30.0) -> int:
    """The pid of ``python -m module`` started under ``parent``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for p in Path("/proc").iterdir():
            if not p.name.isdigit():
                continue
            try:
                cmd = (p / "cmdline").read_bytes().split(b"\0")
                ppid = int((p / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            if ppid == parent and b"-m" in cmd and module.encode() in cmd:
                return int(p.name)
        time.sleep(0.05)
    raise RuntimeError(f"no {module} process under {parent}")


def run_cpu(scenario: Path, seconds: float, window_s: float, tmp: Path) -> tuple[dict[str, tuple[float, float]], int, float,
                                                                             Path, Path]:
    """({process: (user, system) us per step}, steps in the window, wall ms per step, the scenario run, its log)."""
    data = anchor_files(yaml.safe_load(scenario.read_text()), scenario.parent)
    data.update(clock="lockstep", duration_s=seconds, checks={})
    path = tmp / "scenario.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    out = tmp / "runs"
    hil = Path(sys.executable).with_name("hil")
    runner = subprocess.Popen([str(hil), "run", str(path), "--out", str(out)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    pids = {"plant": child_pid(runner.pid, "plant_sim"), "controller": child_pid(runner.pid, "controller"),
            "runner (recorder)": runner.pid}
    time.sleep(2.0)  # well past the start
    t0, c0 = time.time_ns(), {k: cpu_s(p) for k, p in pids.items()}
    time.sleep(window_s)
    t1, c1 = time.time_ns(), {k: cpu_s(p) for k, p in pids.items()}
    if runner.wait() != 0:
        raise RuntimeError(f"hil run {path} failed")
    log = read_log(next(out.glob("*/run.mcap")))
    rx = log.states.log_time_ns
    steps = int(np.count_nonzero((rx >= t0) & (rx <= t1)))
    per = {k: ((c1[k][0] - c0[k][0]) * 1e6 / steps, (c1[k][1] - c0[k][1]) * 1e6 / steps) for k in pids}
    return per, steps, (t1 - t0) / 1e6 / steps, path, next(out.glob("*/run.mcap"))


def logged_inputs(scenario_path: Path, log_path: Path, steps: int):
    """(scenario, the first ``steps`` logged states q and dq, and the commands answering them)."""
    sc = load_scenario(scenario_path, robots=load_robot)
    log = read_log(log_path)
    n = min(steps, len(log.states), len(log.commands.effort))
    return sc, log.states.q[:n], log.states.dq[:n], log.commands.effort[:n]


def run_controller(sc):
    """(the controller as the run built it, its reference)."""
    robot, ref = load_robot(sc.robot), compute_reference(sc)
    return make_controller(sc.controller, robot, dt=1.0 / sc.control_rate_hz, seed=sc.seed, ref=ref), ref


def control_step(ctrl, ref, q: np.ndarray, dq: np.ndarray, k: int) -> None:
    """The controller's step on logged state ``k``, as the controller process takes it."""
    j = min(k, len(ref.q) - 1)
    ctrl.step(q[k], dq[k], ref.q[j], ref.dq[j], ref.ddq[j], k=k)


class PeriodPhysics:
    """The plant's physics of one control period on a logged command (the substeps fused into one MuJoCo call
    where the plant fuses them)."""

    def __init__(self, sc, q0: np.ndarray, dq0: np.ndarray) -> None:
        self.physics = ArmPhysics(load_robot(sc.robot), sc.physics_rate_hz, sc.disturbances)
        self.physics.reset(q0, dq0)
        self.sub = sc.substeps

    def period(self, tau: np.ndarray) -> None:
        if self.physics.steady(self.sub):
            self.physics.step(tau, n=self.sub)
        else:
            for _ in range(self.sub):
                self.physics.step(tau)


def step_floor(scenario_path: Path, log_path: Path, steps: int = 2000) -> tuple[float, float]:
    """(controller step, physics of one control period), CPU us each, on the run's first ``steps`` logged states
    and commands, in a loop in this process."""
    sc, q, dq, tau = logged_inputs(scenario_path, log_path, steps)
    ctrl, ref = run_controller(sc)
    t0 = time.process_time()
    for k in range(len(q)):
        control_step(ctrl, ref, q, dq, k)
    ctrl_us = (time.process_time() - t0) * 1e6 / len(q)
    physics = PeriodPhysics(sc, q[0], dq[0])
    t0 = time.process_time()
    for k in range(len(q)):
        physics.period(tau[k])
    return ctrl_us, (time.process_time() - t0) * 1e6 / len(q)


# the controller's side of working_round_trip: answers ping k after the controller's step on logged state k
STEPPING_ECHO = """
import sys, time
sys.path.insert(0, {root!r})
sys.path.insert(0, {bench!r})
from pathlib import Path
from lockstep_cpu import control_step, logged_inputs, run_controller
from harness.transport.session import open_session
sc, q, dq, _ = logged_inputs(Path({scenario!r}), Path({log!r}), {steps})
ctrl, ref = run_controller(sc)
s = open_session({port})
pub = s.declare_publisher("bench/pong", express=True)
pong = bytes(200)
def answer(smp):
    k = int.from_bytes(smp.payload.to_bytes()[:4], "little")
    if k < len(q):
        control_step(ctrl, ref, q, dq, k)
    pub.put(pong)
sub = s.declare_subscriber("bench/ping", answer)
time.sleep({life})
s.close()
"""


def working_round_trip(scenario_path: Path, log_path: Path, steps: int = 2000) -> tuple[float, float]:
    """(round trip p50 us, CPU us per round trip of both processes) of the floor as one exchange: this process
    steps the physics of one control period on logged command k and pings; the other answers after the
    controller's step on logged state k. The two parts run as in a lockstep run, each on waking from a wait
    for the other (on a machine whose caches and clocks cool while a process waits, dearer than in a loop),
    with none of the run's bookkeeping: no MAC, no encoding, no vetting, no records."""
    sc, q, dq, tau = logged_inputs(scenario_path, log_path, steps)
    physics = PeriodPhysics(sc, q[0], dq[0])
    echo = lambda port: STEPPING_ECHO.format(root=str(ROOT), bench=str(ROOT / "bench"), scenario=str(scenario_path),
                                             log=str(log_path), steps=steps, port=port, life=20.0 + len(q) * 0.01)
    return ping_pong(echo, len(q), lambda k: k.to_bytes(4, "little") + bytes(196), lambda k: physics.period(tau[k]),
                     hello=(2**32 - 1).to_bytes(4, "little") + bytes(196), link_s=30.0)


def zenoh_round_trip(pings: int) -> tuple[float, float]:
    """(round trip p50 us, CPU us per round trip of both processes) between two processes over Zenoh."""
    payload = bytes(200)
    echo = lambda port: ECHO.format(root=str(ROOT), port=port, life=3.0 + pings * 0.002)
    return ping_pong(echo, pings, lambda _k: payload, None, hello=payload, link_s=20.0)


def ping_pong(echo_source: Callable[[int], str], pings: int, payload: Callable[[int], bytes],
              before: Callable[[int], None] | None, hello: bytes, link_s: float) -> tuple[float, float]:
    """(round trip p50 us, CPU us per round trip of both processes) of ``pings`` Zenoh round trips with the
    echo process whose code ``echo_source(port)`` is (it answers bench/ping on bench/pong), the run's session
    settings on both sides; ``before(k)`` runs ahead of ping k. ``hello`` is put until the echo answers (it
    may need ``link_s`` to link and build what it needs)."""
    import queue

    port = free_port()
    s = open_session(port, hub=True)
    pongs: queue.SimpleQueue = queue.SimpleQueue()
    sub = s.declare_subscriber("bench/pong", lambda smp: pongs.put(None))
    pub = s.declare_publisher("bench/ping", express=True)
    echo = subprocess.Popen([sys.executable, "-c", echo_source(port)])
    try:
        deadline = time.monotonic() + link_s
        while time.monotonic() < deadline:  # until the echo answers
            pub.put(hello)
            try:
                pongs.get(timeout=0.2)
                break
            except queue.Empty:
                continue
        while not pongs.empty():
            pongs.get()
        mine0, echo0 = resource.getrusage(resource.RUSAGE_SELF), cpu_s(echo.pid)
        rtt = []
        for k in range(pings):
            t = time.perf_counter_ns()
            if before is not None:
                before(k)
            pub.put(payload(k))
            pongs.get(timeout=5)
            rtt.append(time.perf_counter_ns() - t)
        mine1, echo1 = resource.getrusage(resource.RUSAGE_SELF), cpu_s(echo.pid)
        cpu = (mine1.ru_utime + mine1.ru_stime - mine0.ru_utime - mine0.ru_stime) + sum(echo1) - sum(echo0)
        return float(np.median(rtt)) / 1e3, cpu * 1e6 / pings
    finally:
        echo.kill()
        echo.wait()
        del sub
        s.close()


def socketpair_round_trip(pings: int) -> tuple[float, float]:
    """(round trip p50 us, CPU us per round trip of both processes) over a Unix socketpair."""
    a, b = socket.socketpair()
    pid = os.fork()
    if pid == 0:
        a.close()
        while True:
            d = b.recv(512)
            if not d:
                os._exit(0)
            b.sendall(d)
    b.close()
    try:
        msg = bytes(240)
        a.sendall(msg)
        a.recv(512)
        mine0, child0 = resource.getrusage(resource.RUSAGE_SELF), cpu_s(pid)
        rtt = []
        for _ in range(pings):
            t = time.perf_counter_ns()
            a.sendall(msg)
            a.recv(512)
            rtt.append(time.perf_counter_ns() - t)
        mine1, child1 = resource.getrusage(resource.RUSAGE_SELF), cpu_s(pid)
    finally:
        a.close()
        os.waitpid(pid, 0)
    cpu = (mine1.ru_utime + mine1.ru_stime - mine0.ru_utime - mine0.ru_stime) + sum(child1) - sum(child0)
    return float(np.median(rtt)) / 1e3, cpu * 1e6 / pings


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", type=Path, default=ROOT / "scenarios/default.yaml")
    ap.add_argument("--seconds", type=float, default=200.0, help="simulated duration of the measured run")
    ap.add_argument("--window", type=float, default=3.0, help="wall seconds measured, from 2 s into the run")
    ap.add_argument("--pings", type=int, default=2000)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        per, steps, wall_ms, run_scenario, log_path = run_cpu(args.scenario, args.seconds, args.window, Path(tmp))
        ctrl_us, physics_us = step_floor(run_scenario, log_path)
        wrtt, wcpu = working_round_trip(run_scenario, log_path)
    zrtt, zcpu = zenoh_round_trip(args.pings)
    srtt, scpu = socketpair_round_trip(args.pings)
    rate = yaml.safe_load(args.scenario.read_text())["control_rate_hz"]
    print(f"lockstep {args.scenario.name}: {steps} steps measured, {wall_ms * 1e3:.0f} us of wall time per step "
          f"({1e3 / rate / wall_ms:.1f}x real time; 30x would be {1e6 / rate / 30:.0f} us)\n")
    print("| what | CPU us per step or round trip | user | system | round trip p50 (us) |")
    print("|---|---|---|---|---|")
    for name, (u, s) in per.items():
        print(f"| {name} | {u + s:.0f} | {u:.0f} | {s:.0f} | |")
    print(f"| all three | {sum(u + s for u, s in per.values()):.0f} | | | |")
    print(f"| raw: Zenoh ping-pong, two processes | {zcpu:.0f} | | | {zrtt:.0f} |")
    print(f"| raw: socketpair ping-pong, two processes | {scpu:.0f} | | | {srtt:.0f} |")
    print(f"| controller step (in process, the run's states) | {ctrl_us:.0f} | | | |")
    print(f"| physics of one control period (in process) | {physics_us:.0f} | | | |")
    print(f"| raw: physics, Zenoh ping, controller step, pong (two processes, the run's inputs) | {wcpu:.0f} | | | "
          f"{wrtt:.0f} |")
    floor = zcpu + ctrl_us + physics_us
    total = sum(u + s for u, s in per.values())
    print(f"\nfloor (Zenoh round trip + controller step + physics): {floor:.0f} us of CPU per step; the run: {total:.0f} us, "
          f"{total / floor:.2f}x the floor (target <= 1.3x)")
    print(f"floor as one exchange (physics, ping, controller step, pong): {wcpu:.0f} us of CPU per step; the run "
          f"{total / wcpu:.2f}x it")
    return 0


if __name__ == "__main__":
    sys.exit(main())
