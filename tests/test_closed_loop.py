"""End to end: real plant and controller processes over Zenoh, the log read back with mcap."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from harness.contract import vocabulary as vocab
from harness.contract.errors import PathError
from harness.log.reader import read_log
from harness.run.runner import run_scenario

ROOT = Path(__file__).resolve().parent.parent


def write_scenario(tmp_path: Path, name: str = "t", base: str = "scenarios/computed_torque.yaml", **fields) -> Path:
    data = yaml.safe_load((ROOT / base).read_text())
    data.update(name=name, **fields)
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def payloads(log_path: Path) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {}
    with open(log_path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic.rsplit("/", 1)[-1], []).append(message.data)
    return out


def children() -> list[int]:
    """Live child processes of this test process (plant, controller), from /proc."""
    me = os.getpid()
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) == me and fields[0] != "Z":
            pids.append(int(d.name))
    return pids


def test_lockstep_run_records_every_message_once_tracks_and_repeats_byte_for_byte(tmp_path):
    sc = write_scenario(tmp_path, duration_s=2.0)
    a = run_scenario(sc, out=tmp_path / "a")
    assert a.outcome == vocab.FINISHED and a.passed, a.problems
    log = read_log(a.log_path)
    n = 200
    assert list(log.states.seq) == list(range(n))  # each state once, in order, no gap
    assert sorted(log.commands.state_seq) == list(range(n))  # each state answered exactly once
    assert sorted(log.references.state_seq) == list(range(n))
    assert a.metrics["ee_rmse_m"] < 0.001
    assert a.metrics["drops"] == 0
    # the log opens with the standard ROS 2 decoder
    from mcap_ros2.decoder import DecoderFactory

    with open(a.log_path, "rb") as f:
        decoded = [m for *_x, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=[
            t.topic for t in log.channels if t.topic.endswith("/state")])]
    assert len(decoded) == n and list(decoded[5].position) == list(log.states.q[5])

    b = run_scenario(sc, out=tmp_path / "b")
    pa, pb = payloads(a.log_path), payloads(b.log_path)
    for ch in ("state", "command", "reference"):
        assert pa[ch] == pb[ch], f"{ch} messages differ between two runs of the same seed"
    # a different seed with jitter changes what the plant does
    c = run_scenario(write_scenario(tmp_path, name="t2", duration_s=2.0,
                                    jitter={"state_drop_probability": 0.1}), out=tmp_path / "c")
    assert c.metrics["state_drops"] > 0


def test_realtime_latency_and_drops_match_what_was_injected(tmp_path):
    sc = write_scenario(tmp_path, duration_s=3.0, clock="realtime", watchdog_ms=200,
                        jitter={"state_latency": {"constant_ms": 3, "random_ms": 4, "distribution": "uniform"},
                                "command_latency": {"constant_ms": 2},
                                "state_drop_probability": 0.05})
    r = run_scenario(sc, out=tmp_path)
    assert r.outcome == vocab.FINISHED, r.problems
    log = read_log(r.log_path)
    from harness.evaluate.metrics import applied_commands

    lat = applied_commands(log).latency_ns / 1e6
    assert len(lat) > 200
    # configured: 3 + U(0, 4) + 2 ms; on top come the round trip, the compute and the plant's 1 kHz ticks
    # (a delayed state leaves at the first tick after it is due, a command takes effect at the first tick after)
    assert lat.min() >= 5.0 - 0.05
    assert 7.0 <= np.median(lat) <= 7.0 + 3.5
    spread = np.percentile(lat, 90) - np.percentile(lat, 10)
    assert 0.8 * 3.2 - 0.5 <= spread <= 3.2 + 2.0  # U(0,4): p90 - p10 = 3.2 ms
    end = [st for _t, _s, st in log.statuses if st.node == "plant" and st.state == vocab.FINISHED][0]
    injected = json.loads(end.detail)["states_dropped"]
    assert injected > 0 and r.metrics["state_drops"] == injected


def _run_in_thread(sc: Path, out: Path, module: bytes):
    """Start ``run_scenario(sc)`` in a thread; once it runs, (the thread, its result dict, the pid of its
    process running ``python -m module``)."""
    result = {}
    running = threading.Event()
    t = threading.Thread(target=lambda: result.update(r=run_scenario(
        sc, out=out, say=lambda s: running.set() if s.startswith("running") else None)))
    t.start()
    assert running.wait(60), "the run never started"
    pid = None
    deadline = time.monotonic() + 30
    while pid is None and time.monotonic() < deadline:
        for child in children():
            try:
                cmd = Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if module in cmd and b"-m" in cmd:
                pid = child
        time.sleep(0.05)
    assert pid is not None
    return t, result, pid


def _run_and_kill_controller(sc: Path, out: Path):
    """Run ``sc`` and SIGKILL its controller 1.5 s after the start; None if the run ended before the kill."""
    t, result, victim = _run_in_thread(sc, out, b"controller")
    time.sleep(1.5)  # mid-run: the runner said start 1.5 s ago
    try:
        os.kill(victim, signal.SIGKILL)
        killed = True
    except ProcessLookupError:
        killed = False  # a loaded machine stalled the controller past the watchdog before we got to it
    t.join(60)
    assert not t.is_alive()
    return result["r"] if killed else None


def test_killed_controller_trips_the_watchdog_and_leaves_no_process(tmp_path):
    # W = 60 ms rather than the FR3's 20: on a loaded 2-core machine a Python process can stall 20 ms,
    # and the test is about the watchdog answering a dead controller, not about scheduling
    W = 60
    sc = write_scenario(tmp_path, duration_s=6.0, clock="realtime", watchdog_ms=W)
    for attempt in range(3):
        r = _run_and_kill_controller(sc, tmp_path / f"try{attempt}")
        if r is not None:
            break
    assert r is not None, "the controller died on its own before the kill, three times"
    assert not r.passed and r.outcome == vocab.ABORTED
    assert any("controller" in p for p in r.problems)
    log = read_log(r.log_path)  # readable
    trips = [e for _t, _s, e in log.events if e.kind == "watchdog"]
    assert len(trips) == 1
    last_applied = max(st.applied_at_ns for _t, _s, st in log.statuses if st.node == "plant" and st.applied_at_ns)
    period_ns = 10_000_000
    assert trips[0].stamp_ns - last_applied <= W * 1_000_000 + period_ns
    assert not children()


def test_torque_beyond_the_limits_is_clamped_and_reported(tmp_path):
    # the controller fights a 60 Nm torque on joint 1 with a 50 Nm motor: infeasible on purpose
    sc = write_scenario(tmp_path, duration_s=1.0, disturbances=[{"kind": "joint_torque", "torque": [60, 0, 0], "onset_s": 0.2}],
                        checks={}, allow_infeasible=True)
    r = run_scenario(sc, out=tmp_path)
    log = read_log(r.log_path)
    assert any(e.kind == "torque_clamped" for _t, _s, e in log.events)
    assert np.abs(log.commands.effort[:, 0]).max() > 50.0
    assert np.abs(log.states.effort[:, 0]).max() <= 50.0 + 1e-9  # what the plant applied


def test_unreachable_path_fails_before_any_process_starts(tmp_path):
    sc = write_scenario(tmp_path, path={"kind": "hypotrochoid", "c": 0.05, "period_s": 10, "centre": [2.0, 0, 0]})
    with pytest.raises(PathError, match="reach"):
        run_scenario(sc, out=tmp_path / "runs")
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())
    assert not children()


def test_the_plants_own_stall_is_not_blamed_on_the_controller(tmp_path):
    """The plant stopped (SIGSTOP) for 0.3 s mid-run, within the watchdog's 0.5 s: it sent no state meanwhile, so
    the controller could answer none. The run goes on to its end, no watchdog trip, and the final status reports
    the plant's stall. Counting the stall as the controller's silence (as the watchdog did) trips it; a stall
    longer than the watchdog is the harness's error (tests/test_plant_edges.py)."""
    sc = write_scenario(tmp_path, duration_s=3.0, clock="realtime", watchdog_ms=500)
    t, result, plant = _run_in_thread(sc, tmp_path / "runs", b"plant_sim")
    time.sleep(1.0)
    os.kill(plant, signal.SIGSTOP)
    time.sleep(0.3)
    os.kill(plant, signal.SIGCONT)
    t.join(60)
    r = result["r"]
    log = read_log(r.log_path)
    assert r.outcome == vocab.FINISHED, [e.detail for _t, _s, e in log.events]
    assert not [e for _t, _s, e in log.events if e.kind == "watchdog"]
    end = [st for _t, _s, st in log.statuses if st.node == "plant" and st.state == vocab.FINISHED][0]
    status = json.loads(end.detail)
    assert status["plant_stalls"] >= 1 and status["plant_stall_max_ms"] >= 290
