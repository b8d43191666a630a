"""The FR3 bridge against franka-sim, an FR3 protocol emulator that is not ours.

Every test starts its own emulator on a fresh loopback address and stops it by
PID. Timing on this machine is noisy (2 shared cores, a Python emulator at
~1 kHz): where a test is not about the watchdog it uses a generous one.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
import zenoh
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as hs
from mcap.reader import make_reader

from fr3_bridge.emulator_process import Emulator
from fr3_bridge.safety import TorqueGuard
from harness.cli.main import main as hil_main
from harness.contract import auth, wire
from harness.contract import vocabulary as vocab
from harness.contract.errors import RunError
from harness.log.reader import read_log
from harness.model.robots import load_robot
from harness.run.runner import run_scenario
from harness.transport.endpoint import command_problem
from harness.transport.session import free_port, open_session

ROOT = Path(__file__).resolve().parent.parent
FR3 = load_robot("fr3")
TAU_MAX = np.asarray(FR3.tau_max)


@pytest.fixture
def emulator(tmp_path):
    """An emulator that trips its reflex after 20 lost commands, as an FR3 does."""
    emu = Emulator(tmp_path / "franka-sim.log")
    yield emu
    emu.stop()


@pytest.fixture
def lenient_emulator(tmp_path):
    """One that counts lost commands but does not abort on them: for the tests that are not about the
    reflex, so that a loaded machine (the emulator is Python and was seen stalling >1 s) cannot fail them."""
    emu = Emulator(tmp_path / "franka-sim.log", comm_constraints=False)
    yield emu
    emu.stop()


def fr3_scenario(tmp_path: Path, name: str = "fr3t", base: str = "fr3_hypotrochoid.yaml", **fields) -> Path:
    data = yaml.safe_load((ROOT / "scenarios" / base).read_text())
    data.update(name=name, **fields)
    if "model" in data["controller"]:  # the copy lives elsewhere: anchor the model file where the original is
        data["controller"]["model"] = str((ROOT / "scenarios" / data["controller"]["model"]).resolve())
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def channels(log_path: Path) -> dict[str, tuple[str, bytes]]:
    """channel suffix -> (schema name, schema text)"""
    with open(log_path, "rb") as f:
        summary = make_reader(f).get_summary()
    schemas = summary.schemas
    return {c.topic.rsplit("/", 1)[-1]: (schemas[c.schema_id].name, schemas[c.schema_id].data)
            for c in summary.channels.values()}


def plant_summary(log_path: Path) -> dict:
    log = read_log(log_path)
    ends = [s for _t, _q, s in log.statuses if s.node == "plant" and s.state in (vocab.FINISHED, vocab.ABORTED)]
    assert ends, "no final plant status in the log"
    return json.loads(ends[-1].detail)


# ------------------------------------------------------------------ sim and fr3, same scenario


@pytest.mark.parametrize("base", ["fr3_hypotrochoid.yaml", "fr3_hypotrochoid_koopman.yaml"])
def test_sim_and_fr3_give_logs_of_the_same_shape_and_both_track(tmp_path, request, base):
    # 4 s of the hypotrochoid; a generous watchdog: this test is about tracking, not timing.
    # Both controllers: the computed-torque baseline and the paper's Koopman MPC with GESO
    sc = fr3_scenario(tmp_path, base=base, duration_s=4.0, watchdog_ms=400)
    sim = run_scenario(sc, plant="sim", out=tmp_path / "sim")
    # the emulator only now: idle it takes a quarter of a core at nice -10, and on 2 cores the sim run's
    # realtime loop then saw latency bursts past a control period, which the Koopman MPC does not ride out
    # (its observer takes a late command for a disturbance; figures in bench/latency_aware.md)
    emulator = request.getfixturevalue("lenient_emulator")
    real = run_scenario(sc, plant="fr3", robot_ip=emulator.ip, out=tmp_path / "fr3")
    for r in (sim, real):
        # the scenario's bound, and no error event; the log checks on the controller's own command stream
        # (e.g. its torque rate over wall-clock state stamps) depend on this machine's scheduling and are
        # the bridge's to enforce on the way to the robot (see the bad-command test), so they are not asserted
        bound = {c.name: c for c in r.checks if c.name in ("ee_rmse", "ee_max_err", "error_events")}
        assert r.outcome == vocab.FINISHED and not r.problems, f"{r.scenario.plant}: {r.outcome} {r.problems}"
        assert set(bound) == {"ee_rmse", "ee_max_err", "error_events"}
        assert all(c.verdict == "pass" and c.value <= c.limit for c in bound.values()), [c.line() for c in bound.values()]
        assert not [e for e in r.events if e.severity == "error"]
        assert r.metrics["paired_states"] >= 0.95 * r.scenario.n_steps
        complete = next(c for c in r.checks if c.name == "complete")
        assert complete.passed and f"all {r.scenario.n_steps} states" in complete.detail, complete.line()
        assert r.verdict == "success" and r.passed, (r.scenario.plant, [c.line() for c in r.checks if not c.passed])
    cs, cf = channels(sim.log_path), channels(real.log_path)
    # the same channels with the same schemas; the bridge adds its 1 kHz stream and its events
    # (start move, stop); a clean sim run has no event channel because it had nothing to say
    core = {wire.STATE, wire.COMMAND, wire.REFERENCE, wire.STATUS}
    assert core <= set(cs) and core <= set(cf)
    assert set(cf) - set(cs) <= {wire.STATE_RAW, wire.EVENT} and wire.STATE_RAW in cf
    for log_channels in (cs, cf):
        for ch, (name, text) in log_channels.items():
            want = wire.CHANNEL_TYPES[ch].SCHEMA
            assert (name, text.decode()) == (want, wire.SCHEMAS[want]), ch
    summary = plant_summary(real.log_path)
    # the sim plant's own diagnostics (a watchdog trip's silence, its loop's stalls) are its alone
    sim_only = {"watchdog_silence_ms", "plant_stalls", "plant_stall_max_ms", "plant_stall_windows_ns", "periods_held"}
    assert set(plant_summary(sim.log_path)) - sim_only <= set(summary)
    assert summary["stop_reason"] == "end of run"
    assert summary["robot_load_kg"] == 0.0  # robot: fr3 has no payload, and the bridge told the robot so
    raw = read_log(real.log_path).states_raw
    assert len(raw) >= 0.8 * 1000 * real.scenario.duration_s  # the emulator sends ~880-930 states a second
    assert hil_main(["info", str(sim.log_path)]) == 0
    assert hil_main(["info", str(real.log_path)]) == 0


# ------------------------------------------------------------------ controller killed


def _children() -> list[int]:
    me, pids = os.getpid(), []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == me and fields[0] != "Z":
                pids.append(int(d.name))
    return pids


def _child_running(module: bytes) -> int | None:
    for pid in _children():
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if module in cmd and b"-m" in cmd:
            return pid
    return None


WATCHDOG_MS = 60


class EmulatorStalled(Exception):
    """franka-sim (Python) went silent on its own for longer than its reflex allows and tripped itself."""


def _stalled_itself(text: str) -> bool:
    # the bridge's libfranka_error event says how long it waited for the robot's state in the last second
    m = re.search(r"max wait for the robot's state ([0-9.]+) ms, max bridge compute ([0-9.]+) ms", text)
    return bool(m) and float(m.group(1)) > 20.0 and float(m.group(2)) < 20.0


def _run_and_kill_the_controller(tmp_path: Path, emulator):
    tmp_path.mkdir(parents=True, exist_ok=True)
    # 60 ms, not the default 20: on this shared 2-core machine a live 200 Hz controller was seen silent for
    # 20.5 ms. The bridge writes to the robot every 1 ms whatever the watchdog, so the robot's reflex
    # (20 lost 1 ms cycles) never comes into it: what is tested is that the bridge stops the arm itself.
    sc = fr3_scenario(tmp_path, duration_s=8.0, watchdog_ms=WATCHDOG_MS)
    out = tmp_path / "runs"
    result: dict = {}
    t = threading.Thread(target=lambda: result.update(r=run_scenario(sc, plant="fr3", robot_ip=emulator.ip, out=out)))
    t.start()
    victim, logs, deadline = None, [], time.monotonic() + 60
    while time.monotonic() < deadline:
        logs = list(out.glob("*/plant.log"))
        victim = _child_running(b"controller")
        if (victim and logs and "start_pose_reached" in logs[0].read_text()) or not t.is_alive():
            break
        time.sleep(0.05)
    time.sleep(1.5 if t.is_alive() else 0.0)  # mid-run
    text = logs[0].read_text() if logs else ""
    killed = False
    if t.is_alive() and "libfranka_error" not in text and victim is not None:
        try:
            os.kill(victim, signal.SIGKILL)
            killed = True
        except ProcessLookupError:  # it ended on its own: the run ended, see why below
            pass
    if not killed:
        t.join(60)
        text = logs[0].read_text() if logs else ""
        if _stalled_itself(text):
            raise EmulatorStalled(text[-600:])
        raise AssertionError("the run ended before the controller was killed: " + text[-1500:])
    t.join(60)
    assert not t.is_alive()
    return result["r"]


def test_killed_controller_the_bridge_stops_the_arm_before_the_robot_reflex(tmp_path):
    import pylibfranka as pf

    # the emulator trips its reflex like an FR3; on a loaded machine it can stall itself past it before the
    # controller is even killed (the bridge's event then shows a long wait for the robot's state and a
    # short compute of its own): that attempt says nothing about the bridge and is made once more
    for attempt in range(3):
        emulator = Emulator(tmp_path / f"franka-sim-{attempt}.log")
        try:
            r = _run_and_kill_the_controller(tmp_path / f"a{attempt}", emulator)
            _check_killed_controller_run(r, emulator, pf)
            return
        except EmulatorStalled as exc:
            stalled = str(exc)
        finally:
            emulator.stop()  # whatever happened: never leave an emulator behind
    raise AssertionError(f"the emulator stalled itself on every attempt; last: {stalled}")


def _check_killed_controller_run(r, emulator, pf) -> None:
    assert r.outcome == vocab.ABORTED and not r.passed
    log = read_log(r.log_path)
    kinds = [e.kind for _t, _s, e in log.events if e.source == "plant"]
    assert "watchdog" in kinds and "motion_finished" in kinds
    assert "libfranka_error" not in kinds  # the emulator never saw a missed command
    trip = next(e for _t, _s, e in log.events if e.kind == "watchdog")
    last_applied = max(st.applied_at_ns for _t, _s, st in log.statuses if st.node == "plant" and st.applied_at_ns)
    # the bridge reacted within its watchdog plus a few 1 kHz cycles of scheduling noise
    assert trip.stamp_ns - last_applied <= (WATCHDOG_MS + 15) * 1e6
    summary = plant_summary(r.log_path)
    assert summary["stop_reason"] == "watchdog"
    # the robot ended the motion cleanly: no reflex (communication_constraints_violation) on record
    robot = pf.Robot(emulator.ip, pf.RealtimeConfig.kIgnore)
    state = robot.read_once()
    assert not bool(state.last_motion_errors), str(state.last_motion_errors)
    assert not bool(state.current_errors), str(state.current_errors)
    assert float(np.max(np.abs(state.dq))) < 0.05
    del robot
    assert set(_children()) <= {emulator.proc.pid}  # plant and controller are gone; the emulator is ours


# ------------------------------------------------------------------ bad commands never reach writeOnce


finite = hs.floats(-200.0, 200.0, allow_nan=False)
bad_vector = hs.one_of(
    hs.lists(finite, min_size=7, max_size=7),  # within and beyond the limits, big steps between them
    hs.lists(hs.sampled_from([float("nan"), float("inf"), -float("inf"), 1e308, -1e308, 0.0]), min_size=7, max_size=7),
    hs.lists(finite, min_size=0, max_size=12).filter(lambda v: len(v) != 7),  # wrong length
)


class _Runner:
    """Just enough of the runner and a controller to feed the bridge arbitrary commands."""

    def __init__(self, ns: str, port: int, key_dir: Path) -> None:
        self.ns = ns
        self.key = auth.new_key()  # the bridge takes commands and the start only when signed with it
        self.key_file = auth.write_key_file(self.key, key_dir / "run.key")
        self.session = open_session(port, hub=True)
        self.status_pub = self.session.declare_publisher(wire.key(ns, wire.STATUS))
        self.cmd_pub = self.session.declare_publisher(wire.key(ns, wire.COMMAND))
        self.ready = threading.Event()
        self.ended: list[wire.Status] = []
        self.newest_state = -1
        self.raw: list[tuple[int, np.ndarray]] = []  # (robot time ns, tau_J_d as the robot reported it)
        self._subs = [
            self.session.declare_subscriber(wire.key(ns, wire.STATUS), self._on_status),
            self.session.declare_subscriber(wire.key(ns, wire.STATE), self._on_state),
            self.session.declare_subscriber(wire.key(ns, wire.STATE_RAW), self._on_raw),
            self.session.declare_subscriber(wire.key(ns, wire.EVENT),
                                            lambda s: self.events.append(wire.Event.decode(s.payload.to_bytes()))),
        ]
        self.events: list[wire.Event] = []
        self._seq = 0

    def _on_status(self, s: zenoh.Sample) -> None:
        st = wire.Status.decode(s.payload.to_bytes())
        if st.node == "plant" and st.state == vocab.READY:
            self.ready.set()
        if st.node == "plant" and st.state in (vocab.FINISHED, vocab.ABORTED):
            self.ended.append(st)

    def _on_state(self, s: zenoh.Sample) -> None:
        self.newest_state = wire.seq_from_attachment(s.attachment.to_bytes())

    def _on_raw(self, s: zenoh.Sample) -> None:
        m = wire.JointState.decode(s.payload.to_bytes())
        self.raw.append((int(m.frame_id.split("=")[1]), m.effort))

    def tell(self, state: str) -> None:
        detail = wire.handshake_detail() if state == vocab.START else ""
        payload = wire.Status(time.time_ns(), "runner", state, detail=detail).encode()
        self.status_pub.put(payload, attachment=auth.signed_attachment(self.key, wire.key(self.ns, wire.STATUS), 0, payload))

    def command(self, effort: list[float]) -> None:
        msg = wire.TorqueCommand(time.time_ns(), max(self.newest_state, 0), np.asarray(effort, dtype=float))
        payload = msg.encode()
        self.cmd_pub.put(payload, attachment=auth.signed_attachment(self.key, wire.key(self.ns, wire.COMMAND), self._seq,
                                                                    payload))
        self._seq += 1

    def close(self) -> None:
        self.session.close()


# each example is a ~10 s bridge run: no shrinking (a failing sequence is reported as drawn)
@settings(max_examples=3, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True,
          phases=[Phase.explicit, Phase.generate])
@given(hs.lists(bad_vector, min_size=40, max_size=120))
def test_bad_commands_never_reach_write_once_outside_the_limits(tmp_path_factory, commands):
    tmp = tmp_path_factory.mktemp("bad")
    emu = Emulator(tmp / "franka-sim.log", comm_constraints=False)  # about torques, not timing
    try:
        sc = fr3_scenario(tmp, duration_s=1.5, watchdog_ms=2000)
        port = free_port()
        ns = f"hil/bad_{os.getpid()}_{port}"
        runner = _Runner(ns, port, tmp)
        log = open(tmp / "bridge.log", "wb")
        bridge = subprocess.Popen([sys.executable, "-m", "fr3_bridge", "--scenario", str(sc), "--ns", ns,
                                   "--port", str(port), "--robot-ip", emu.ip, "--key-file", str(runner.key_file)],
                                  stdout=log, stderr=subprocess.STDOUT)
        try:
            assert runner.ready.wait(60), (tmp / "bridge.log").read_text()[-2000:]
            runner.tell(vocab.START)
            deadline = time.monotonic() + 10  # a command must answer a state the bridge sent: wait for the first
            while runner.newest_state < 0 and time.monotonic() < deadline:
                time.sleep(0.005)
            for effort in commands * (1 + 300 // len(commands)):  # ~1.5 s at 200 Hz, then the run ends
                if runner.ended:
                    break
                runner.command(effort)
                time.sleep(0.005)
            assert bridge.wait(30) in (0, 1), (tmp / "bridge.log").read_text()[-2000:]
        finally:
            if bridge.poll() is None:
                bridge.kill()
            runner.close()
            log.close()
        assert runner.ended, "the bridge never reported its end"
        summary = json.loads(runner.ended[-1].detail)
        assert "libfranka_error" not in (tmp / "bridge.log").read_text()
        # what the emulator reports it was sent, cycle by cycle
        t = np.array([r[0] for r in runner.raw], dtype=np.int64)
        tau = np.array([r[1] for r in runner.raw])
        assert len(t) > 1000
        assert np.all(np.abs(tau) <= TAU_MAX + 1e-9)
        order = np.argsort(t, kind="stable")
        t, tau = t[order], tau[order]
        dt = np.diff(t) / 1e9
        keep = dt > 0
        rate = np.abs(np.diff(tau, axis=0))[keep] / dt[keep, None]
        assert rate.max() <= 1000.0, f"{rate.max():.1f} Nm/s"
        assert summary["robot_tau_J_d_max_ratio"] <= 1.0
        assert summary["robot_tau_J_d_max_rate_nm_s"] <= 1000.0
        n_bad = sum(1 for c in commands if command_problem(np.asarray(c, float), 7) is not None)
        assert (summary["commands_rejected"] > 0) == (n_bad > 0)
    finally:
        emu.stop()


@given(hs.lists(hs.tuples(hs.lists(finite, min_size=7, max_size=7), hs.lists(finite, min_size=7, max_size=7)),
                min_size=1, max_size=50),
       hs.lists(hs.floats(-3.0, 3.0), min_size=7, max_size=7))
def test_the_guard_keeps_every_output_inside_torque_and_rate_limits(steps, q):
    guard = TorqueGuard(FR3.tau_max, 1000.0, FR3.q_min, FR3.q_max)
    q = np.clip(np.asarray(q), FR3.q_min, FR3.q_max)
    robot_last = np.zeros(7)
    for target, dq in steps:
        before = guard.last.copy()
        out, _rep = guard(np.asarray(target), q, np.asarray(dq), robot_last)
        assert np.all(np.abs(out) <= TAU_MAX)
        assert np.all(np.abs(out - before) <= 1.0 + 1e-9)  # 1000 Nm/s over one 1 ms cycle
        assert np.all(np.abs(out - robot_last) <= 1.0 + 1e-9)
        robot_last = out.copy()  # the guard's output buffer is its own: the next call overwrites it


def _reference_guard(guard: TorqueGuard, target, q, dq, robot_last, last):
    """The guard as first written (allocating freely): the allocation-free one must agree with it exactly."""
    from fr3_bridge.safety import GUARD_DAMPING, GUARD_MARGIN_RAD, GUARD_STIFFNESS, HARD_MARGIN_RAD

    guarded = []
    tau = np.array(target, dtype=float)
    lo_pen = (guard.q_min + GUARD_MARGIN_RAD) - q
    hi_pen = q - (guard.q_max - GUARD_MARGIN_RAD)
    for j in np.flatnonzero((lo_pen > 0) | (hi_pen > 0)):
        if lo_pen[j] > 0:
            push = GUARD_STIFFNESS * lo_pen[j] - GUARD_DAMPING * min(dq[j], 0.0)
            if tau[j] < push:
                tau[j] = push
                guarded.append(int(j))
        else:
            push = -GUARD_STIFFNESS * hi_pen[j] - GUARD_DAMPING * max(dq[j], 0.0)
            if tau[j] > push:
                tau[j] = push
                guarded.append(int(j))
    hard = np.flatnonzero((q < guard.q_min + HARD_MARGIN_RAD) | (q > guard.q_max - HARD_MARGIN_RAD)).tolist()
    clipped = np.clip(tau, -guard.tau_max, guard.tau_max)
    clamped = bool(np.any(clipped != tau))
    if robot_last is None:
        lo, hi = last - guard.step_max, last + guard.step_max
    else:
        lo = np.maximum(last, robot_last) - guard.step_max
        hi = np.minimum(last, robot_last) + guard.step_max
        apart = lo > hi
        lo = np.where(apart, robot_last, lo)
        hi = np.where(apart, robot_last, hi)
    out = np.clip(clipped, lo, hi)
    return out, clamped, bool(np.any(out != clipped)), guarded, hard


near_limit = hs.floats(-0.15, 0.15)  # offsets from a joint limit: inside, at and beyond the guard and hard margins


@given(hs.lists(hs.tuples(hs.lists(finite, min_size=7, max_size=7), hs.lists(hs.floats(-3.0, 3.0), min_size=7, max_size=7),
                          hs.lists(hs.tuples(hs.booleans(), near_limit, hs.floats(0.0, 1.0)), min_size=7, max_size=7),
                          hs.one_of(hs.none(), hs.lists(finite, min_size=7, max_size=7))),
                min_size=1, max_size=30))
def test_the_guard_without_allocations_does_exactly_what_the_allocating_one_did(steps):
    guard = TorqueGuard(FR3.tau_max, 1000.0, FR3.q_min, FR3.q_max)
    for target, dq, where, robot_last in steps:
        # each joint near its lower or upper limit, or anywhere in its range
        q = np.array([(FR3.q_min[j] + off if low else FR3.q_max[j] - off) if frac < 0.7
                      else FR3.q_min[j] + frac * (FR3.q_max[j] - FR3.q_min[j])
                      for j, (low, off, frac) in enumerate(where)])
        dq, rl = np.asarray(dq), None if robot_last is None else np.asarray(robot_last)
        want = _reference_guard(guard, target, q, dq, rl, guard.last.copy())
        out, rep = guard(np.asarray(target), q, dq, rl)
        assert np.array_equal(out, want[0]) and np.array_equal(guard.last, want[0])
        assert (rep.clamped, rep.rate_limited, rep.guarded, rep.at_hard_limit) == want[1:]


@given(bad_vector)
def test_validation_rejects_exactly_the_unusable_commands(v):
    a = np.asarray(v, dtype=float)
    usable = a.shape == (7,) and bool(np.all(np.isfinite(a)))
    assert (command_problem(a, 7) is None) == usable


# ------------------------------------------------------------------ a robot reflex, and --recover


def test_a_robot_reflex_becomes_an_event_and_recover_clears_it(tmp_path, emulator):
    """Freeze the bridge for 0.3 s: the emulator misses 20+ commands and trips its reflex, as an FR3 would."""
    import pylibfranka as pf

    sc = fr3_scenario(tmp_path, duration_s=5.0, watchdog_ms=3000)  # no controller here: the watchdog must wait
    port = free_port()
    ns = f"hil/reflex_{os.getpid()}_{port}"
    runner = _Runner(ns, port, tmp_path)
    log = open(tmp_path / "bridge.log", "wb")
    bridge = subprocess.Popen([sys.executable, "-m", "fr3_bridge", "--scenario", str(sc), "--ns", ns, "--port", str(port),
                               "--robot-ip", emulator.ip, "--recover", "--key-file", str(runner.key_file)],
                              stdout=log, stderr=subprocess.STDOUT)
    try:
        assert runner.ready.wait(60), (tmp_path / "bridge.log").read_text()[-2000:]
        runner.tell(vocab.START)  # no commands: the bridge holds the start pose until its watchdog
        time.sleep(0.5)
        assert bridge.poll() is None, (tmp_path / "bridge.log").read_text()[-2000:]
        os.kill(bridge.pid, signal.SIGSTOP)
        time.sleep(0.3)
        os.kill(bridge.pid, signal.SIGCONT)
        rc = bridge.wait(30)
    finally:
        if bridge.poll() is None:
            bridge.kill()
        time.sleep(0.1)
        runner.close()
        log.close()
    assert rc == 1
    kinds = {e.kind: e for e in runner.events}
    assert "communication_constraints_violation" in kinds["libfranka_error"].detail
    assert kinds["error_recovery"].severity == "info"
    assert runner.ended and runner.ended[-1].state == vocab.ABORTED
    state = pf.Robot(emulator.ip, pf.RealtimeConfig.kIgnore).read_once()
    assert not bool(state.current_errors), str(state.current_errors)  # recovered: ready for the next run


# ------------------------------------------------------------------ unreachable robot


@pytest.mark.parametrize("ip", ["127.0.0.254", "192.0.2.1"])  # nothing listening; a documentation-only network
def test_unreachable_robot_is_a_clear_error_naming_the_ip_within_seconds(tmp_path, ip):
    sc = fr3_scenario(tmp_path, duration_s=2.0)
    t0 = time.monotonic()
    with pytest.raises(RunError) as exc:
        run_scenario(sc, plant="fr3", robot_ip=ip, out=tmp_path)
    elapsed = time.monotonic() - t0
    assert ip in str(exc.value) and "FCI port" in str(exc.value)
    assert elapsed < 15.0  # the 3 s connect timeout, process start-up and the reference solve on a loaded machine


def test_plant_fr3_without_an_address_says_so(tmp_path):
    with pytest.raises(RunError, match="--robot-ip"):
        run_scenario(fr3_scenario(tmp_path), plant="fr3", out=tmp_path)


def test_a_failed_terminate_on_failure_criterion_stops_the_arm_on_the_bridge(tmp_path, lenient_emulator):
    from tests.test_criteria import assert_stopped_at_the_first_state_past

    bound_mm = 2.0
    crit = [{"name": "close", "metric": "ee_error", "reduce": "max", "success": f"<= {bound_mm} mm",
             "terminate_on_failure": True}]
    sc = fr3_scenario(tmp_path, duration_s=4.0, watchdog_ms=400, checks={}, criteria=crit)
    r = run_scenario(sc, plant="fr3", robot_ip=lenient_emulator.ip, out=tmp_path / "fr3")
    log = read_log(r.log_path)
    assert r.outcome == vocab.ABORTED and r.verdict == "failure", (r.outcome, r.problems)
    assert_stopped_at_the_first_state_past(log, bound_mm / 1e3, "fr3")
    assert plant_summary(r.log_path)["stop_reason"] == "criterion failed"
    done = [e for _t, _s, e in log.events if e.kind == vocab.MOTION_FINISHED]
    assert done and "arm stopped" in done[0].detail  # the damped stop ran and ended the motion cleanly


# ------------------------------------------------------------------ an emulated arm with a known truth


def test_the_emulator_builds_an_arm_with_chosen_friction_and_payload_and_serves_it(tmp_path):
    """A truth for calibration: franka-sim's FR3 with other armature, friction and a payload at the flange."""
    import mujoco
    import pylibfranka as pf

    from fr3_bridge.emulator_process import EMU_MJCF, EMU_PYTHON, LAUNCHER

    out = tmp_path / "truth.xml"
    subprocess.run([str(EMU_PYTHON), str(LAUNCHER), "build-mjcf", "--out", str(out), "--armature", "0.1",
                    "--frictionloss", "0.4", "--payload-mass", "1.5", "--payload-com", "0", "0", "0.05"],
                   check=True, capture_output=True, timeout=120)
    truth, plain = mujoco.MjModel.from_xml_path(str(out)), mujoco.MjModel.from_xml_path(str(EMU_MJCF))
    assert np.allclose(truth.dof_armature, 0.1) and np.allclose(truth.dof_frictionloss, 0.4)
    assert truth.body_mass.sum() == pytest.approx(plain.body_mass.sum() + 1.5)
    link7 = truth.body("link7")
    assert link7.ipos[2] > plain.body("link7").ipos[2]  # the payload sits beyond the flange (0.107 + 0.05 m)
    emu = Emulator(tmp_path / "franka-sim.log", mjcf=out)
    try:
        state = pf.Robot(emu.ip, pf.RealtimeConfig.kIgnore).read_once()
        assert len(state.q) == 7
    finally:
        emu.stop()


def test_a_robot_file_over_the_fr3_runs_on_the_bridge_and_another_arm_is_refused(tmp_path, lenient_emulator):
    """The calibrated twin's scenario (robot: a file over fr3 with its drives and a payload measured) runs on
    the arm as it is: the controller's model knows the armature, the bridge tells the robot of the payload
    (setLoad), whose weight the robot then holds up as it does the links'; the bridge's gravity is that one."""
    lab = {"file": "fr3", "name": "fr3_lab",
           "dynamics": {"armature": [0.3] * 7, "damping": [5.0] * 7, "payload": {"mass": 0.5, "com": [0, 0, 0.05]}}}
    sc = fr3_scenario(tmp_path, duration_s=3.0, watchdog_ms=400, robot=lab)
    r = run_scenario(sc, plant="fr3", robot_ip=lenient_emulator.ip, out=tmp_path / "fr3")
    assert r.outcome == vocab.FINISHED and r.verdict == "success", (r.outcome, r.problems)
    assert plant_summary(r.log_path)["robot_load_kg"] == 0.5  # read back from the robot's state
    # the emulator's own drives known to the controller: tracks closely (its arm carries no payload, so the
    # configured 0.5 kg is held up where none hangs, and the controller's feedback takes that out)
    assert r.metrics["ee_rmse_m"] < 0.005
    other = fr3_scenario(tmp_path, "other", duration_s=1.0, robot="serial_7r")
    with pytest.raises(RunError, match="needs robot: fr3"):
        run_scenario(other, plant="fr3", robot_ip=lenient_emulator.ip, out=tmp_path / "other")


def test_calibrating_the_sim_from_bridge_runs_on_an_emulated_arm_with_a_known_truth(tmp_path):
    """Sim to real, against a truth: franka-sim built with other drives than the default (rotor inertia 0.5 kg
    m^2, damping 3 N m s/rad, Coulomb friction 0.2 N m on every joint) and a 1 kg payload 5 cm beyond the
    flange stands for the arm; the calibration excitation runs on it through the bridge, `hil calibrate` fits
    the sim's FR3 to its log (every parameter: drives, payload, delay), recovers each value, and the fitted
    file replays the arm's log through the sim far closer than the plain FR3 model does."""
    from fr3_bridge.emulator_process import EMU_PYTHON, LAUNCHER
    from harness.contract.robot_file import robot_file
    from harness.evaluate.compare import replay_errors

    truth = tmp_path / "truth.xml"
    subprocess.run([str(EMU_PYTHON), str(LAUNCHER), "build-mjcf", "--out", str(truth), "--armature", "0.5",
                    "--damping", "3", "--frictionloss", "0.2", "--payload-mass", "1", "--payload-com", "0", "0",
                    "0.05"], check=True, capture_output=True, timeout=120)
    emu = Emulator(tmp_path / "franka-sim.log", comm_constraints=False, mjcf=truth)
    try:
        sc = tmp_path / "calibrate_fr3.yaml"
        sc.write_text((ROOT / "scenarios" / "calibrate_fr3.yaml").read_text())
        run = run_scenario(sc, plant="fr3", robot_ip=emu.ip, out=tmp_path / "arm")
    finally:
        emu.stop()
    assert run.outcome == vocab.FINISHED and run.verdict == "success", (run.outcome, run.problems)
    lab = tmp_path / "fr3_lab.yaml"
    assert hil_main(["calibrate", str(run.log_path), "--robot", "fr3", "--out", str(lab)]) == 0
    fitted = robot_file(str(lab)).dynamics
    print("fitted", fitted.armature, fitted.damping, fitted.frictionloss, fitted.payload, fitted.delay_ms)
    # each within 10 % of the truth (measured on the three truths of bench/sim_to_real.md: within 0.83 %)
    assert np.allclose(fitted.armature, 0.5, rtol=0.1), fitted.armature
    assert np.allclose(fitted.damping, 3.0, rtol=0.1), fitted.damping
    assert np.allclose(fitted.frictionloss, 0.2, rtol=0.1), fitted.frictionloss
    assert fitted.payload is not None and fitted.payload.mass == pytest.approx(1.0, rel=0.1), fitted.payload
    assert np.allclose(fitted.payload.com, [0.0, 0.0, 0.05], atol=0.005), fitted.payload.com
    # the emulator's command answering state k acts from state k + 2 (fr3_bridge.emulator.step_with_the_stream):
    # 1 ms, or less when an answer came before the step (measured 0.92-0.95 ms)
    assert 0.5 <= fitted.delay_ms <= 1.1, fitted.delay_ms
    log = read_log(run.log_path)
    plain = replay_errors(log, load_robot("fr3"), horizons_s=(0.5,)).median[0].max()
    calibrated = replay_errors(log, load_robot(str(lab)), horizons_s=(0.5,)).median[0].max()
    print(f"replay at 0.5 s, worst joint median: plain {plain * 1e3:.1f} mrad, calibrated {calibrated * 1e3:.1f} mrad")
    assert calibrated * 10 <= plain, (plain, calibrated)
