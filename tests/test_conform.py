"""``hil conform`` against external controllers that each get one thing of the wire wrong
(tests/_misbehaving_controller.py): the report names that thing, by the rule it breaks and the reason, and
blames nothing else; the run has a real run's defaults; the controller's output is kept; a run with
malformed commands is scored, sealed and readable by every tool, with the controller's FAILURE as verdict."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import yaml

from conftest import ROOT
from harness.contract.errors import CHECK_FAILED, PASSED
from harness.contract.scenario import Scenario
from harness.log.reader import read_log
from harness.run.conform import conform

CONTROLLER = ROOT / "tests" / "_misbehaving_controller.py"


def _conform(tmp_path: Path, fault: str, *, clock: str = "lockstep", timeout_s: float = 30.0, extra: str = ""):
    return conform(f"{sys.executable} {CONTROLLER} {{connect}} --fault {fault} {extra}", clock=clock,
                   out=tmp_path / "runs", timeout_s=timeout_s)


def _by_name(c) -> dict:
    return {chk.name: chk for chk in c.checks}


def _only_failing(c, *names: str) -> dict:
    checks = _by_name(c)
    assert not c.passed
    assert {n for n, chk in checks.items() if chk.verdict == "fail"} == set(names), [chk.line() for chk in c.checks]
    return checks


def test_conform_runs_with_a_real_runs_defaults_and_keeps_the_controllers_output(tmp_path):
    c = _conform(tmp_path, "none")
    assert c.passed, [chk.line() for chk in c.checks]
    assert [chk.name for chk in c.checks] == ["joined", "command_shape", "commands_finite", "torque_limits", "sequence",
                                              "answered_once", "complete", "latency", "refused", "exit_status"]
    sc = Scenario.model_validate(yaml.safe_load((tmp_path / "runs" / "conform_serial_3r_lockstep.yaml").read_text()))
    default = Scenario.model_validate({**sc.model_dump(mode="json"), "watchdog_ms": None})
    assert sc.watchdog_ms is None and sc.watchdog_limit_ms == default.watchdog_limit_ms == 50
    assert sc.lockstep_timeout_s == Scenario.model_fields["lockstep_timeout_s"].default
    assert "deadline 50 ms" in _by_name(c)["latency"].detail
    assert c.controller_log == c.run_dir / "controller.log" and c.controller_log.exists()


def test_a_controller_that_answers_twice_fails_answered_once_and_its_duplicates_are_no_drops(tmp_path):
    c = _conform(tmp_path, "twice")
    checks = _by_name(c)
    assert not c.passed and checks["answered_once"].verdict == "fail"
    assert all(checks[n].passed for n in ("joined", "command_shape", "sequence", "complete", "latency", "exit_status"))
    assert "200 state(s) answered more than once" in checks["answered_once"].detail
    m = c.result.metrics
    assert m["command_duplicates"] == 200 and m["command_drops"] == 0 and m["drops"] == 0, m


def test_a_controller_that_names_the_wrong_state_fails_sequence_and_refused(tmp_path):
    # realtime: in lockstep the plant waits lockstep_timeout_s (10 s) for an answer that names its state
    c = _conform(tmp_path, "wrong_seq", clock="realtime")
    checks = _by_name(c)
    assert not c.passed and checks["joined"].passed and checks["command_shape"].passed
    assert "answer a state the plant never sent" in checks["sequence"].detail, checks["sequence"].line()
    assert checks["refused"].verdict == "fail" and "not one of the last" in checks["refused"].detail
    assert checks["answered_once"].passed and checks["exit_status"].passed
    m = c.result.metrics
    assert m["commands_unusable"] == m["commands"] > 0 and m["command_drops"] == 0, m


def test_a_controller_that_sends_nan_fails_command_shape_and_commands_finite(tmp_path):
    c = _conform(tmp_path, "nan")
    checks = _by_name(c)
    assert not c.passed and checks["joined"].passed and checks["sequence"].passed and checks["answered_once"].passed
    n = c.result.metrics["commands"]  # every answer refused: each period held, the watchdog stops the arm at 50 ms
    assert c.result.outcome == "aborted" and 5 <= n < 200, (c.result.outcome, n)
    assert checks["command_shape"].verdict == "fail" and f"{n} with non-finite values" in checks["command_shape"].detail
    assert checks["commands_finite"].verdict == "fail"
    assert "non-finite values at joints [0]" in checks["refused"].detail
    assert c.result.metrics["commands_unusable"] == n and c.result.metrics["command_drops"] == 0


def test_a_silent_controller_fails_for_sending_no_command(tmp_path):
    # realtime, as above: lockstep would wait lockstep_timeout_s for the first answer
    c = _conform(tmp_path, "silent", clock="realtime")
    checks = _by_name(c)
    assert not c.passed and checks["joined"].passed and checks["exit_status"].passed
    assert checks["commands_finite"].verdict == "fail" and checks["commands_finite"].detail == "no commands in the log"
    assert checks["command_shape"].verdict == "skip" and checks["answered_once"].verdict == "skip"


def test_a_controller_with_the_wrong_key_is_said_not_to_have_joined(tmp_path):
    c = _conform(tmp_path, "wrong_key", timeout_s=2.0)
    checks = _only_failing(c, "joined")
    assert c.result is None
    assert "no ready status with the run key's MAC" in checks["joined"].detail and "another key" in checks["joined"].detail
    assert checks["exit_status"].verdict == "skip"


def test_a_controller_of_another_wire_version_is_said_not_to_have_joined(tmp_path):
    c = _conform(tmp_path, "wire_version")
    checks = _only_failing(c, "joined")
    assert "announced wire version 0; this run speaks 1" in checks["joined"].detail


def test_a_controller_that_breaks_the_exit_contract_fails_exit_status(tmp_path):
    c = _conform(tmp_path, "none", extra="--exit 3")
    checks = _only_failing(c, "exit_status")
    assert "exited with status 3" in checks["exit_status"].detail and "status 0 within 5 s" in checks["exit_status"].detail


def test_wrong_length_commands_fail_command_shape_and_no_rule_crashes(tmp_path):
    c = _conform(tmp_path, "wrong_length")
    checks = _by_name(c)
    assert not c.passed and checks["joined"].passed and checks["sequence"].passed
    assert checks["command_shape"].verdict == "fail"
    n = c.result.metrics["commands"]  # every answer refused: the watchdog stops the arm at 50 ms of plant time
    assert c.result.outcome == "aborted" and f"{n} with 4 values, robot serial_3r has 3 joints" in checks["command_shape"].detail
    assert checks["torque_limits"].verdict == "skip" and "command_shape" in checks["torque_limits"].detail
    assert "4 values, robot has 3 joints" in checks["refused"].detail
    assert not any("could not evaluate" in chk.detail for chk in c.result.checks), [x.line() for x in c.result.checks]


def _hil(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "harness.cli.main", *args], capture_output=True, text=True, timeout=120)


def test_one_wrong_length_command_is_scored_and_every_tool_reads_the_log(tmp_path):
    """The run is the controller's FAILURE (exit 1), never a harness error: scored, sealed, plotted, and
    check, audit and info read its log."""
    out = _hil("conform", f"{sys.executable} {CONTROLLER} {{connect}} --fault one_wrong_length", "--out", str(tmp_path))
    assert out.returncode == CHECK_FAILED, out.stdout + out.stderr
    assert "FAIL  command_shape" in out.stdout and "1 of 200 command(s)" in out.stdout, out.stdout
    run_dir = next(tmp_path.glob("conform_serial_3r_lockstep-*"))
    assert (run_dir / "metrics.json").exists() and (run_dir / "run.svg").exists()
    log = read_log(run_dir / "run.mcap")
    assert log.metadata["seal"]["outcome"] == "finished"
    assert log.commands.lengths.tolist().count(4) == 1 and len(log.commands) == 200
    check = _hil("check", str(run_dir / "run.mcap"))
    assert check.returncode == CHECK_FAILED and "FAIL  command_shape" in check.stdout, check.stdout + check.stderr
    audit = _hil("audit", str(run_dir / "run.mcap"))
    assert audit.returncode == CHECK_FAILED and "PASS  messages" in audit.stdout, audit.stdout + audit.stderr
    info = _hil("info", str(run_dir / "run.mcap"))
    assert info.returncode == PASSED and not info.stderr and "error:" not in info.stdout, info.stdout + info.stderr


def test_conform_help_states_the_controllers_exit_status_contract():
    out = _hil("conform", "--help")
    assert out.returncode == 0 and "exits with status 0 within 5 s" in " ".join(out.stdout.split())
