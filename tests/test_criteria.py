"""Criteria: each judged on its own against an independent reading of the log; grades, windows, the run's
verdict, expectations, terminate_on_failure, and harness errors kept apart from the controller's failures."""

from __future__ import annotations

import math
import os
import typing
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yaml

from harness.contract import vocabulary as vocab
from harness.contract.criteria import parse_bound
from harness.contract.errors import ScenarioError
from harness.contract.scenario import parse_scenario
from harness.evaluate.checks import check_log
from harness.evaluate.verdict import run_verdict
from harness.log.reader import read_log
from harness.model.robots import load_robot
from harness.run.runner import run_scenario

ROOT = Path(__file__).resolve().parent.parent
BASE = {**yaml.safe_load((ROOT / "scenarios/computed_torque.yaml").read_text()), "checks": {}, "duration_s": 2.0}
PUSH = [{"kind": "joint_torque", "torque": 2.0, "onset_s": 1.0}]


def _write(tmp_path: Path, name: str, **fields) -> Path:
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump({**BASE, "name": name, **fields}, sort_keys=False))
    return p


def _scenario(**fields):
    return parse_scenario(yaml.safe_dump({**BASE, "name": "judged", **fields}), robots=load_robot)


def ee_error(log, robot_name: str = "serial_3r") -> tuple[np.ndarray, np.ndarray]:
    """(run time, |FK(q) - ee_ref|) per state, by pinocchio on the robot's MJCF, paired by seq here."""
    robot = load_robot(robot_name)
    model = pin.buildModelFromMJCF(str(robot.model_path))
    data = model.createData()
    frame = model.getFrameId(robot.ee_frame)
    ref = {int(s): i for i, s in enumerate(log.references.state_seq)}
    t, e = [], []
    t0 = int(log.states.stamp_ns.min())
    for i, s in enumerate(log.states.seq):
        j = ref.get(int(s))
        if j is None:
            continue
        pin.framesForwardKinematics(model, data, log.states.q[i])
        t.append((int(log.states.stamp_ns[i]) - t0) / 1e9)
        e.append(np.linalg.norm(data.oMf[frame].translation - log.references.ee[j]))
    return np.array(t), np.array(e)


@pytest.fixture(scope="module")
def pushed(tmp_path_factory):
    """One 2 s computed-torque run, pushed by 2 Nm per joint from 1 s: its log and an independent ee error."""
    tmp = tmp_path_factory.mktemp("pushed")
    r = run_scenario(_write(tmp, "pushed", disturbances=PUSH), out=tmp / "runs")
    assert r.outcome == vocab.FINISHED, r.problems
    log = read_log(r.log_path)
    return log, *ee_error(log)


def _judge(log, **fields):
    checks = check_log(log, scenario=_scenario(disturbances=PUSH, **fields))
    return {c.name: c for c in checks}, checks


def test_bounds_take_units_and_refuse_ones_that_measure_something_else():
    assert parse_bound("<= 5 mm", "m").hi == pytest.approx(0.005)
    assert parse_bound(">= 90 deg/s", "rad/s").lo == pytest.approx(math.pi / 2)
    b = parse_bound("2..3 ms", "s")
    assert (b.lo, b.hi, b.holds(0.0025), b.holds(0.004)) == (pytest.approx(0.002), pytest.approx(0.003), True, False)
    assert parse_bound(0.01, "m").holds(0.01) and not parse_bound(0.01, "m").holds(math.nan)
    with pytest.raises(ValueError, match="does not measure m"):
        parse_bound("<= 5 deg", "m")
    with pytest.raises(ValueError, match="not a bound"):
        parse_bound("about 5 mm", "m")


@pytest.mark.parametrize("criterion, says", [
    ({"metric": "ee_error", "success": "<= 5 s"}, "criteria.0: Value error, unit 's' in '<= 5 s' does not measure m"),
    ({"metric": "ee_error", "success": "<= 5 mm", "terminate_on_failure": True}, "needs a failure that is final"),
    ({"metric": "latency", "reduce": "max", "success": "<= 5 ms", "terminate_on_failure": True},
     "the plant cannot compute latency as the run goes"),
    ({"metric": "ee_error", "success": "<= 5 mm", "window": {"after": 3}}, "disturbance 3 does not exist"),
    ({"metric": "ee_speed", "success": 1}, "criteria.0.metric"),
])
def test_a_bad_criterion_is_refused_naming_the_field(criterion, says):
    with pytest.raises(ScenarioError) as e:
        _scenario(disturbances=PUSH, criteria=[criterion])
    assert says in str(e.value), str(e.value)


def test_two_criteria_of_one_name_are_refused():
    c = {"metric": "ee_error", "success": "<= 5 mm"}
    with pytest.raises(ScenarioError, match="ee_error_rms named twice"):
        _scenario(criteria=[c, c])


def test_each_criterion_is_the_independent_value_over_its_window(pushed):
    log, t, e = pushed
    checks, _ = _judge(log, criteria=[
        {"name": "all", "metric": "ee_error", "success": "<= 1 m"},
        {"name": "after", "metric": "ee_error", "reduce": "max", "success": "<= 1 m",
         "window": {"after": "onset", "for_s": 0.5}},
        {"name": "late", "metric": "ee_error", "reduce": "max", "success": "<= 1 m",
         "window": {"after": 0, "eventually_within_s": 0.6}},
        {"name": "before", "metric": "ee_error", "reduce": "p95", "success": "<= 1 m", "window": {"for_s": 1.0}},
    ])
    assert checks["all"].value == pytest.approx(np.sqrt(np.mean(e**2)), rel=1e-9)
    assert checks["after"].value == pytest.approx(e[(t >= 1.0 - 1e-9) & (t < 1.5 - 1e-9)].max(), rel=1e-9)
    assert checks["late"].value == pytest.approx(e[t >= 1.6 - 1e-9].max(), rel=1e-9)
    assert checks["before"].value == pytest.approx(np.percentile(e[t < 1.0 - 1e-9], 95), rel=1e-9)
    assert checks["after"].value > 2 * checks["before"].value  # the push shows in its window, not before it


def test_grades_follow_the_bounds_and_the_run_verdict_follows_the_grades(pushed):
    log, _t, e = pushed
    v_mm = np.sqrt(np.mean(e**2)) * 1e3
    crit = [
        {"name": "ok", "metric": "ee_error", "success": f"<= {2 * v_mm} mm"},
        {"name": "meh", "metric": "ee_error", "success": f"<= {v_mm / 2} mm", "acceptable": f"<= {2 * v_mm} mm"},
        {"name": "bad", "metric": "ee_error", "success": f"<= {v_mm / 4} mm", "acceptable": f"<= {v_mm / 2} mm",
         "optional": True},
    ]
    checks, all_checks = _judge(log, criteria=crit)
    assert [checks[n].grade for n in ("ok", "meh", "bad")] == ["success", "acceptable", "failure"]
    assert f"= {v_mm:.4g} mm" in checks["ok"].detail  # shown in the unit the bound was written in
    assert checks["bad"].passed and run_verdict(all_checks) == "acceptable"  # optional: the run is not failed
    crit[2] = {**crit[2], "optional": False}
    _, all_checks = _judge(log, criteria=crit)
    assert run_verdict(all_checks) == "failure"
    checks, all_checks = _judge(log, criteria=crit[:1])
    assert run_verdict(all_checks) == "success"


def test_a_max_that_fails_says_when_and_a_window_that_never_opens_is_skipped(pushed):
    log, t, e = pushed
    bound = float(np.median(e[t >= 1.0]))
    checks, _ = _judge(log, criteria=[
        {"name": "cap", "metric": "ee_error", "reduce": "max", "success": bound, "window": {"after": "onset"}},
    ])
    first = t[(t >= 1.0 - 1e-9) & (e > bound)][0]
    assert checks["cap"].grade == "failure" and checks["cap"].at_s == pytest.approx(first)
    quiet = check_log(log, scenario=_scenario(criteria=[{"metric": "ee_error", "success": 1,
                                                         "window": {"after": "onset"}}]))
    assert [c for c in quiet if c.name == "ee_error_rms"][0].verdict == "skip"  # the log's onset is no one's


def test_terminate_on_failure_stops_the_run_at_the_first_state_past_the_bound(tmp_path):
    hard = [{"kind": "joint_torque", "torque": 8.0, "onset_s": 1.0}]
    free = run_scenario(_write(tmp_path, "free", disturbances=hard), out=tmp_path / "runs")
    t, e = ee_error(read_log(free.log_path))
    bound_mm = 20.0
    crossing = int(np.flatnonzero(e > bound_mm / 1e3)[0])
    assert 100 <= crossing < 190  # after the push, well before the end: the stop has something to cut
    crit = [{"name": "stop", "metric": "ee_error", "reduce": "max", "success": f"<= {bound_mm} mm",
             "terminate_on_failure": True}]
    cut = run_scenario(_write(tmp_path, "cut", disturbances=hard, criteria=crit), out=tmp_path / "runs")
    log = read_log(cut.log_path)
    stops = [e for _t, _s, e in log.events if e.kind == vocab.CRITERION_FAILED]
    assert cut.outcome == vocab.ABORTED and len(stops) == 1 and stops[0].detail.startswith("stop: ee_error = ")
    # the same states as the free run up to the one past the bound, then 0.2 s of the arm being stopped
    assert log.states.seq.tolist() == list(range(crossing + 21))
    np.testing.assert_array_equal(log.states.q[: crossing + 1], read_log(free.log_path).states.q[: crossing + 1])
    assert (stops[0].stamp_ns - log.states.stamp_ns[0]) / 1e9 == pytest.approx(t[crossing])
    speed = np.abs(log.states.dq).max(axis=1)
    assert speed[-1] < 0.5 * speed[crossing]  # held against gravity and damped: it slows down
    assert not {c.name for c in cut.checks if c.verdict == "fail"} & {"sequence"}  # a stopped plant awaits no answer
    judged = {c.name: c for c in cut.checks}
    assert judged["stop"].grade == "failure" and judged["stop"].at_s == pytest.approx(t[crossing])
    assert cut.verdict == "failure" and not cut.passed


def assert_stopped_at_the_first_state_past(log, bound_m: float, robot_name: str = "serial_3r") -> None:
    """A realtime run stopped by a terminate_on_failure criterion on ee_error: the last state sent is the
    first whose independent ee error is past the bound, and the criterion_failed event is at its time."""
    t, e = ee_error(log, robot_name)
    past = np.flatnonzero(e > bound_m)
    stops = [ev for _t, _s, ev in log.events if ev.kind == vocab.CRITERION_FAILED]
    assert len(past) and len(stops) == 1, (len(past), [ev.kind for _t, _s, ev in log.events])
    i = int(past[0])
    at = (stops[0].stamp_ns - log.states.stamp_ns[0]) / 1e9
    assert 0 <= at - t[i] < 0.05, (at, t[i])  # at that state (judged as it was sampled), not later
    assert t[-1] - t[i] <= 0.2 + 0.05  # then the stop, and the end


def test_terminate_on_failure_stops_a_realtime_run_too(tmp_path):
    hard = [{"kind": "joint_torque", "torque": 8.0, "onset_s": 0.5}]
    crit = [{"metric": "ee_error", "reduce": "max", "success": "<= 20 mm", "terminate_on_failure": True}]
    r = run_scenario(_write(tmp_path, "rt", clock="realtime", disturbances=hard, criteria=crit), out=tmp_path / "runs")
    log = read_log(r.log_path)
    assert r.outcome == vocab.ABORTED and len(log.states) < 190, (r.outcome, len(log.states))
    assert_stopped_at_the_first_state_past(log, 0.020)


def test_expect_failure_passes_a_run_that_fails_and_fails_one_that_does_not(tmp_path):
    trip = _write(tmp_path, "trip", clock="realtime", duration_s=1.5, expect="failure",
                  jitter={"partitions": [{"onset_s": 0.5, "duration_s": 0.5}]})
    p = subprocess.run([sys.executable, "-m", "harness.cli.main", "run", str(trip), "--out", str(tmp_path / "runs")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "verdict          FAILURE, expected failure" in p.stdout and "watchdog" in p.stdout
    calm = _write(tmp_path, "calm", duration_s=1.0, expect="failure")
    p = subprocess.run([sys.executable, "-m", "harness.cli.main", "run", str(calm), "--out", str(tmp_path / "runs")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 1 and "verdict          SUCCESS, expected failure" in p.stdout, p.stdout + p.stderr


def test_expect_error_passes_a_scenario_the_harness_refuses(tmp_path):
    three = [{"kind": "actuator_fault", "gain": -0.6, "onset_s": 0.5},
             {"kind": "joint_torque", "torque": 10, "onset_s": 0.7},
             {"kind": "ee_force", "force": [20, 20, 20], "onset_s": 0.9}]
    for expect, status in (("error", 0), ("success", 2)):
        sc = _write(tmp_path, f"three_{expect}", disturbances=three, expect=expect)
        p = subprocess.run([sys.executable, "-m", "harness.cli.main", "run", str(sc), "--out", str(tmp_path / "runs")],
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == status and "infeasible" in p.stdout + p.stderr, p.stdout + p.stderr
        assert "Traceback" not in p.stderr


CRASHY = '''
from controller.base import Controller
from hil_example_pd import JointPd


class Crashy(JointPd):
    def step(self, q, dq, q_ref, dq_ref, ddq_ref, k=0):
        if k == 50:
            raise RuntimeError("the controller under test broke")
        return super().step(q, dq, q_ref, dq_ref, ddq_ref, k)
'''


def test_a_controller_that_crashes_is_a_failure_of_the_system_under_test_not_a_harness_error(tmp_path, monkeypatch):
    (tmp_path / "crashy_controller.py").write_text(CRASHY)
    monkeypatch.syspath_prepend(str(tmp_path))  # the runner validates the plug-in's params: it imports it too
    sc = _write(tmp_path, "crashy", duration_s=1.0, lockstep_timeout_s=2.0,
                controller={"kind": "python", "entry": "crashy_controller:Crashy", "params": {"kp": 50, "kd": 3}})
    env = {"PYTHONPATH": f"{tmp_path}:{ROOT}"}
    p = subprocess.run([sys.executable, "-m", "harness.cli.main", "run", str(sc), "--out", str(tmp_path / "runs")],
                       capture_output=True, text=True, timeout=120, env={**os.environ, **env})
    assert p.returncode == 1, p.stdout + p.stderr
    assert "verdict          FAILURE" in p.stdout and "controller_timeout" in p.stdout, p.stdout
    logs = list((tmp_path / "runs").glob("crashy-*/controller.log"))
    assert logs and "the controller under test broke" in logs[0].read_text()


def test_the_live_monitor_samples_every_live_metric_and_refuses_one_it_has_no_sample_for():
    from harness.contract.criteria import METRICS
    from harness.model.ik import joint_reference
    from harness.model.monitor import CriterionMonitor

    sc = _scenario(criteria=[{"metric": "ee_error", "reduce": "max", "success": "<= 5 mm",
                              "terminate_on_failure": True}])
    robot = load_robot("serial_3r")
    ref = joint_reference(robot, sc.path, np.arange(11) * 0.01)
    monitor = CriterionMonitor(sc, robot, ref)
    q, dq, tau = ref.q[0] + 0.1, np.array([0.5, -2.0, 1.0]), np.array([3.0, -7.0, 1.0])
    expected = {"joint_error": 0.1, "joint_speed": 2.0, "torque": 7.0}
    for name, info in METRICS.items():
        if info.live:
            v = monitor.sample(name, 0, q, dq, tau)
            assert np.isfinite(v) and (name not in expected or np.isclose(v, expected[name])), (name, v)
        else:
            with pytest.raises(ValueError, match=f"metric '{name}' has no sample per state"):
                monitor.sample(name, 0, q, dq, tau)
    with pytest.raises(ValueError, match="metric 'ee_speed' has no sample per state"):
        monitor.sample("ee_speed", 0, q, dq, tau)  # a name of no metric is no torque either


def test_every_metric_has_one_definition_of_its_samples():
    """Each name of the contract's list has a sample function per state (live and in the log) or, declared
    batch-only, a series of the log; no function is keyed by a name the list lacks."""
    from harness.contract.criteria import METRICS, MetricName
    from harness.evaluate.criteria import LOG_SERIES
    from harness.model.metric_samples import STATE_SAMPLES

    live = {n for n, m in METRICS.items() if m.live}
    assert set(STATE_SAMPLES) == live and set(LOG_SERIES) == set(METRICS) - live
    assert set(typing.get_args(MetricName)) == set(METRICS)  # the schema's literal is the list


def test_the_log_judges_each_per_state_metric_with_the_plants_own_sample(pushed):
    """A per-state metric's series in the log is, state for state and bit for bit, what the plant's monitor
    samples of that state against the reference that answered it."""
    from harness.contract.criteria import METRICS
    from harness.contract.reference import JointReference
    from harness.evaluate.criteria import metric_series
    from harness.evaluate.metrics import pair_states_references
    from harness.model.metric_samples import STATE_SAMPLES
    from harness.model.monitor import CriterionMonitor

    log, _t, _e = pushed
    robot = load_robot("serial_3r")
    st, refs = log.states, log.references
    si, ri = pair_states_references(log)
    assert np.all(np.diff(st.stamp_ns) > 0)  # file order is time order: the series' order
    answered = JointReference(np.zeros(len(ri)), refs.q[ri], refs.dq[ri], refs.ddq[ri], refs.ee[ri])
    monitor = CriterionMonitor(_scenario(), robot, answered)
    t0 = int(st.stamp_ns.min())
    for name in (n for n, m in METRICS.items() if m.live):
        v = metric_series(log, robot, name, t0).v
        assert len(v) and np.all(np.isfinite(v)), name
        rows = list(enumerate(si)) if STATE_SAMPLES[name].reference else [(0, i) for i in range(len(st))]
        live = [monitor.sample(name, j, st.q[i], st.dq[i], st.effort[i]) for j, i in rows]
        assert np.array_equal(v, live), name
