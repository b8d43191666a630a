"""The harness dies cleanly: a killed runner takes its processes with it, a signal stops a run or a suite in
order, a hung process is noticed, nothing moves without a log, and a run that applied nothing says so."""

from __future__ import annotations

import json
import os
import re
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from conftest import ROOT
from harness.contract import vocabulary as vocab
from harness.contract.errors import RunError
from harness.evaluate.checks import plant_final_status
from harness.log.reader import read_log
from harness.run.runner import check_free_space, expected_log_bytes, prepare, run_scenario

CT = ROOT / "scenarios" / "computed_torque.yaml"
HIL = [sys.executable, "-m", "harness.cli.main"]


def _scenario(tmp_path: Path, name: str = "s", **change) -> Path:
    # a generous watchdog: these tests are about stopping, and a busy CI machine must not end the run first
    data = {**yaml.safe_load(CT.read_text()), "name": name, "watchdog_ms": 500, **change}
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def _processes_of(ns: str) -> list[int]:
    """PIDs whose command line names the run's namespace (its plant and controller)."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            if ns.encode() in (d / "cmdline").read_bytes():
                pids.append(int(d.name))
        except OSError:
            continue
    return pids


def _start_run(tmp_path: Path, scenario: Path, *extra: str) -> tuple[subprocess.Popen, str]:
    """``hil run`` in the background; returns it and the run's namespace once the run is going."""
    p = subprocess.Popen([*HIL, "run", str(scenario), "--out", str(tmp_path / "runs"), *extra], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    ns = None
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        line = p.stderr.readline()
        m = re.search(r" on (hil/run_\w+) via", line)
        ns = ns or (m.group(1) if m else None)
        if line.startswith("running"):
            return p, ns
        if not line and p.poll() is not None:
            break
    p.kill()
    raise AssertionError(f"the run did not start: {p.stderr.read()}")


def _gone_within(ns: str, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if not _processes_of(ns):
            return True
        time.sleep(0.1)
    return False


@pytest.mark.parametrize("sig", [signal.SIGKILL])
def test_a_killed_runner_takes_its_plant_and_controller_with_it(tmp_path, sig):  # SIGTERM and SIGINT: below
    p, ns = _start_run(tmp_path, _scenario(tmp_path, clock="realtime", duration_s=30.0))
    assert len(_processes_of(ns)) == 2
    p.send_signal(sig)
    p.wait(10)
    # on main before this, both ran on to the end of the scenario (30 s), unrecorded
    assert _gone_within(ns, 5.0), f"still running after the runner died: {_processes_of(ns)}"


@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_stops_a_run_in_order_with_its_log_sealed_and_summary_printed(tmp_path, sig, status):
    p, ns = _start_run(tmp_path, _scenario(tmp_path, clock="realtime", duration_s=30.0))
    time.sleep(1.0)
    p.send_signal(sig)
    out, err = p.communicate(timeout=60)
    assert p.returncode == status, out + err
    assert "Traceback" not in err and "interrupted" in out
    assert _gone_within(ns, 2.0)
    log_path = Path(re.search(r"log\s+(\S+run\.mcap)", out).group(1))
    log = read_log(log_path)
    assert log.metadata["seal"]["outcome"] == vocab.INTERRUPTED
    assert "metrics" in log.metadata
    checks = subprocess.run([*HIL, "check", str(log_path)], capture_output=True, text=True, timeout=60)
    assert checks.returncode == 1 and "FAIL  complete" in checks.stdout  # never a pass
    audit = subprocess.run([*HIL, "audit", str(log_path)], capture_output=True, text=True, timeout=120)
    assert audit.returncode == 1 and "FAIL  complete" in audit.stdout, audit.stdout  # nor an audit pass


@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_stops_a_suite_and_the_report_has_what_finished(tmp_path, sig, status):
    quick = _scenario(tmp_path, "quick", duration_s=0.5)
    slow = _scenario(tmp_path, "slow", clock="realtime", duration_s=40.0)
    later = [_scenario(tmp_path, f"later{i}", duration_s=0.5) for i in range(3)]
    suite = tmp_path / "suite.yaml"
    suite.write_text(yaml.safe_dump({"name": "stopme", "scenarios": [str(quick), str(slow), *map(str, later)]}))
    p = subprocess.Popen([*HIL, "suite", str(suite), "--jobs", "1", "--out", str(tmp_path / "out")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list((tmp_path / "out" / "runs").glob("slow-*/run.mcap")):
        time.sleep(0.2)
    time.sleep(1.5)
    t0 = time.monotonic()
    p.send_signal(sig)
    out, err = p.communicate(timeout=60)
    assert time.monotonic() - t0 < 30  # not the 40 s scenario, nor the three after it
    assert p.returncode == status, out + err
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    by_id = {s["id"]: s for s in summary["scenarios"]}
    assert summary["interrupted"] is True and summary["not_run"] == 3
    assert by_id["quick"]["verdict"] == "pass"
    assert by_id["slow"]["verdict"] == "error" and "interrupted" in by_id["slow"]["error"]
    assert (tmp_path / "out" / "index.html").is_file() and (tmp_path / "out" / "junit.xml").is_file()


def test_a_hung_plant_in_lockstep_is_noticed_within_the_lockstep_timeout(tmp_path):
    p, ns = _start_run(tmp_path, _scenario(tmp_path, duration_s=60.0, lockstep_timeout_s=2.0))
    plant = next(pid for pid in _processes_of(ns) if b"plant_sim" in Path(f"/proc/{pid}/cmdline").read_bytes())
    os.kill(plant, signal.SIGSTOP)
    t0 = time.monotonic()
    out, err = p.communicate(timeout=60)
    assert time.monotonic() - t0 < 2.0 + 1.0 + 5.0 + 5.0  # silence rule, the stop's grace, scoring
    # a hung plant is the harness failing, not the controller under test: exit 2, verdict ERROR
    assert p.returncode == 2 and "nothing on the wire" in out and "hung" in out and "verdict          ERROR" in out
    assert _gone_within(ns, 2.0)


def test_a_run_in_which_no_command_took_effect_trips_the_watchdog_and_counts_every_drop(tmp_path):
    # lockstep_timeout_s is also the realtime grace before the first command: a short one, so the test is short
    sc = _scenario(tmp_path, clock="realtime", duration_s=3.0, watchdog_ms=100, lockstep_timeout_s=1.0,
                   jitter={"command_drop_probability": 0.99})
    r = run_scenario(sc, out=tmp_path / "runs", say=lambda s: None)
    log = read_log(r.log_path)
    assert [e for _t, _s, e in log.events if e.kind == vocab.WATCHDOG]  # on main: no event, the arm drifted
    final = plant_final_status(log)
    assert r.metrics["command_drops"] >= final.commands_dropped - 1 > 0  # on main: drops 0
    assert not r.passed


def test_no_motion_without_a_log_when_the_disk_fills_mid_run(tmp_path):
    """RLIMIT_FSIZE stands in for a full disk (no mount needed): the log stops growing at 600 kB, a few seconds
    into the run (the attachments take half of that)."""
    sc = _scenario(tmp_path, clock="realtime", duration_s=30.0)

    def small_files() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead
        resource.setrlimit(resource.RLIMIT_FSIZE, (600_000, 600_000))

    t0 = time.monotonic()
    r = subprocess.run([*HIL, "run", str(sc), "--out", str(tmp_path / "runs")], capture_output=True, text=True,
                       timeout=120, preexec_fn=small_files)
    assert time.monotonic() - t0 < 25  # the arm was stopped, not run to the end of 30 s unrecorded
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "recording" in r.stderr and "failed" in r.stderr


def test_a_disk_full_at_the_start_is_a_prompt_error_not_a_hang(tmp_path):
    sc = _scenario(tmp_path, clock="realtime", duration_s=30.0)

    def no_room() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (2_000, 2_000))

    t0 = time.monotonic()
    r = subprocess.run([*HIL, "run", str(sc), "--out", str(tmp_path / "runs")], capture_output=True, text=True,
                       timeout=120, preexec_fn=no_room)
    assert time.monotonic() - t0 < 20  # on main: more than 10 minutes
    assert r.returncode == 2 and "Traceback" not in r.stderr and "cannot write the run folder" in r.stderr, r.stderr


def test_a_run_that_cannot_fit_on_the_disk_does_not_start(tmp_path):
    plan_free = expected_log_bytes(prepare(_scenario(tmp_path, duration_s=1.0), out=tmp_path / "runs").scenario, 0)
    with pytest.raises(RunError, match="MB free, the run's log needs about"):
        check_free_space(tmp_path / "runs", need=1 << 62)
    check_free_space(tmp_path / "runs", need=plan_free)  # and an ordinary run fits



# A node whose main thread is inside the stop event's own lock when SIGTERM comes: what a second SIGTERM
# during the first one's handler does (the handler's Event.set holds that lock), forced here every time
NODE_SIGNALLED_IN_A_LOCK = """
import os, signal, sys, time
sys.path.insert(0, {root!r})
from harness.transport.node import Node
node = Node("controller", "hil/sigterm_test", {port})
with node.stopped._cond:
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(0.05)  # the handler runs in here, between two bytecodes of this thread
node.stopped.wait()
node.close()
print("stopped:", node.stop_reason, flush=True)
"""


def test_a_sigterm_that_finds_the_node_in_a_lock_stops_it_in_order_not_a_hang():
    """A runner that dies sends its processes SIGTERM (their parent-death signal), maybe more than once; a
    handler that took a lock the interrupted code held hung a controller for good (seen: five nested
    handlers, all waiting on the stop event's lock)."""
    from harness.transport.session import free_port, open_session

    port = free_port()
    hub = open_session(port, hub=True)
    try:
        p = subprocess.Popen([sys.executable, "-c", NODE_SIGNALLED_IN_A_LOCK.format(root=str(ROOT), port=port)],
                             stdout=subprocess.PIPE, text=True)
        try:
            out, _ = p.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            raise AssertionError("the node hung in its SIGTERM handler") from None
        assert p.returncode == 0 and "SIGTERM" in out, out
    finally:
        hub.close()
