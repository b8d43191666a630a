"""The plant at its edges, against real processes: answers that are refused, a plant whose own loop stalls, a
controller that never answers. Nothing may leave the arm moving or blame the controller for the harness."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import ROOT
from harness.contract import vocabulary as vocab
from harness.evaluate.checks import plant_final_status
from harness.log.reader import read_log
from harness.run.runner import run_scenario

BASE = {**yaml.safe_load((ROOT / "scenarios" / "computed_torque.yaml").read_text()), "checks": {}}


@pytest.fixture(autouse=True)
def _misbehaving_importable(monkeypatch):
    """The controller process imports tests/misbehaving.py by its entry."""
    here = str(Path(__file__).resolve().parent)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in (here, os.environ.get("PYTHONPATH")) if p))


def _scenario(tmp_path: Path, name: str, **fields) -> Path:
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump({**BASE, "name": name, **fields}, sort_keys=False))
    return p


def _misbehaving(mode: str, **window) -> dict:
    return {"kind": "python", "entry": "misbehaving:Misbehaving", "params": {"mode": mode, **window}}


def _events(log, kind: str) -> list:
    return [e for _t, _s, e in log.events if e.kind == kind]


def test_lockstep_nan_answers_hold_the_arm_and_the_watchdog_ends_the_run_as_the_controllers_failure(tmp_path):
    # before: each refused answer was stepped over on the last good torque, the arm ran into its joint limits
    r = run_scenario(_scenario(tmp_path, "nan", duration_s=2.0, controller=_misbehaving("nan", from_s=1.0)),
                     out=tmp_path / "runs")
    log = read_log(r.log_path)
    assert r.outcome == vocab.ABORTED and not r.problems and r.verdict == "failure", (r.outcome, r.problems)
    trip = _events(log, vocab.WATCHDOG)
    assert trip and "damped hold" in trip[0].detail and "g(q) - 5 N m s/rad * dq" in trip[0].detail, trip
    assert 1.04 <= trip[0].stamp_ns / 1e9 <= 1.06  # 50 ms (the default watchdog at 100 Hz) after the last usable one
    final = plant_final_status(log)
    assert final.extra["periods_held"] == 5 and final.commands_rejected >= 5
    st = log.states  # held where it was and stopped: no drift to the joint limits
    k = int(np.flatnonzero(st.seq == 100)[0])
    assert float(np.abs(st.dq[-1]).max()) < 0.01 and float(np.abs(st.q[-1] - st.q[k]).max()) < 0.05


def test_lockstep_refused_answers_shorter_than_the_watchdog_are_held_and_the_run_goes_on(tmp_path):
    r = run_scenario(_scenario(tmp_path, "blip", duration_s=1.5,
                               controller=_misbehaving("nan", from_s=0.5, until_s=0.53)), out=tmp_path / "runs")
    log = read_log(r.log_path)
    assert r.outcome == vocab.FINISHED, r.problems
    final = plant_final_status(log)
    assert final.extra["periods_held"] == 3 and final.commands_rejected == 3
    held = _events(log, vocab.ANSWER_REFUSED)
    assert held and "damped hold" in held[0].detail
    # the torque in force while held is the hold's: gravity less damping, not the last good command
    st = log.states
    k = int(np.flatnonzero(st.seq == 51)[0])
    last_good = log.commands.effort[np.flatnonzero(log.commands.state_seq == 49)[0]]
    assert not np.allclose(st.effort[k], last_good)
    assert r.metrics["ee_max_err_m"] < 0.01


def test_realtime_all_answers_refused_trip_the_watchdog_from_the_start_of_motion(tmp_path):
    # before: the watchdog counted from the first applied command, so with none it never fired
    r = run_scenario(_scenario(tmp_path, "short", clock="realtime", duration_s=2.0, controller=_misbehaving("nan")),
                     out=tmp_path / "runs")
    log = read_log(r.log_path)
    assert r.outcome == vocab.ABORTED and r.verdict == "failure", (r.outcome, r.problems)
    trip = _events(log, vocab.WATCHDOG)
    assert trip and "since the start" in trip[0].detail
    t0 = log.states.stamp_ns[0]
    # the watchdog's 50 ms, plus the loop's own tick, and room for the plant's own stalls on a loaded machine
    # (excused, so they delay the trip); before, the arm ran unstopped to the end of the run
    assert (trip[0].stamp_ns - t0) / 1e6 < 300
    assert len(log.states) < 60


def _plant_pid(marker: str, timeout_s: float = 30.0) -> int:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for d in Path("/proc").iterdir():
            if d.name.isdigit():
                try:
                    cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
                except OSError:
                    continue
                if "plant_sim" in cmd and marker in cmd:
                    return int(d.name)
        time.sleep(0.05)
    raise AssertionError(f"no plant process for {marker}")


def _stalled_run(tmp_path: Path, name: str, stall_s: float, **fields):
    said: list[str] = []
    box: dict = {}
    sc = _scenario(tmp_path, name, clock="realtime", duration_s=2.0, **fields)
    t = threading.Thread(target=lambda: box.setdefault("r", run_scenario(sc, out=tmp_path / "runs", say=said.append)))
    t.start()
    pid = _plant_pid(str(tmp_path / "runs"))
    deadline = time.monotonic() + 60
    while not any(s.startswith("running") for s in said) and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.5)
    os.kill(pid, signal.SIGSTOP)
    time.sleep(stall_s)
    os.kill(pid, signal.SIGCONT)
    t.join(120)
    return box["r"]


def test_a_plant_stall_longer_than_the_watchdog_is_the_harness_error_not_the_controllers_latency(tmp_path):
    r = _stalled_run(tmp_path, "stall", 0.65)
    assert r.verdict == "error" and any("plant stalled" in p or "stalled" in p for p in r.problems), r.problems
    log = read_log(r.log_path)
    stop = _events(log, vocab.PLANT_STALL)
    assert stop and stop[-1].severity == vocab.ERROR and "plant stalled" in stop[-1].detail
    assert not _events(log, vocab.WATCHDOG)
    latency = next(c for c in r.checks if c.name == "latency")
    assert latency.passed, latency.detail  # the stall is not the controller's lateness


def test_after_a_short_plant_stall_the_plant_takes_fresh_commands_again(tmp_path):
    # before: after a 0.65 s SIGSTOP no command took effect again and the arm drifted until the watchdog
    r = _stalled_run(tmp_path, "blip", 0.15, watchdog_ms=400)
    log = read_log(r.log_path)
    assert r.outcome == vocab.FINISHED and not r.problems, (r.outcome, r.problems)
    final = plant_final_status(log)
    assert final.extra["plant_stall_max_ms"] >= 150 and final.extra["plant_stall_windows_ns"]
    after = log.states.stamp_ns[0] + int(1.5e9)  # well after the stall: every state's answer takes effect
    applied = {st.applied_state_seq for _t, _s, st in log.statuses if st.state == vocab.RUNNING
               and st.applied_at_ns is not None and st.applied_at_ns > after}
    assert len(applied) >= 40, len(applied)
    latency = next(c for c in r.checks if c.name == "latency")
    assert latency.passed and "excused" in latency.detail, latency.detail
    assert r.metrics["ee_rmse_m"] < 0.02


def test_a_lockstep_plant_waiting_for_an_answer_stops_at_once_when_the_runner_dies(tmp_path):
    # before: the plant blocked in its queue's get for the whole lockstep_timeout_s without looking at its stop
    sc = _scenario(tmp_path, "hang", duration_s=3.0, lockstep_timeout_s=60,
                   controller=_misbehaving("hang", from_s=0.5))
    runner = subprocess.Popen([sys.executable, "-m", "harness.cli.main", "run", str(sc), "--out", str(tmp_path / "runs")],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    pid = _plant_pid(str(tmp_path / "runs"))
    time.sleep(6.0)  # started, and waiting on the hung controller
    assert runner.poll() is None
    runner.kill()
    runner.wait()
    t_kill = time.monotonic()
    while time.monotonic() - t_kill < 10 and Path(f"/proc/{pid}").exists():
        try:
            if (Path(f"/proc/{pid}/stat").read_text().split()[2]) == "Z":
                break
        except OSError:
            break
        time.sleep(0.05)
    gone = time.monotonic() - t_kill
    assert gone < 3.0, f"plant lived {gone:.1f} s after its runner was killed"
