"""Sensor faults change what the plant publishes and nothing the arm does, each as docs/faults.md defines it.

With the zero-torque controller the commands do not depend on the measurement, so in lockstep the arm
moves the same with and without a sensor fault: the logged state of a faulted run against the clean run's
is the fault alone, which the tests compute independently.
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from harness.contract.errors import ScenarioError
from harness.contract.scenario import parse_scenario
from harness.log.reader import read_log
from harness.model.robots import load_robot
from harness.run.runner import run_scenario

BASE = {"name": "s", "robot": "serial_3r", "duration_s": 2.0, "controller": {"kind": "zero_torque"},
        "path": {"kind": "hold"}, "initial": {"q": [0.3, 0.8, -0.6]}, "checks": {}}


def states(tmp_path, name: str, faults: list[dict]):
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump({**BASE, "name": name, "disturbances": faults}))
    r = run_scenario(p, out=tmp_path / "runs")
    assert r.outcome == "finished", r.problems
    s = read_log(r.log_path).states
    return (s.stamp_ns - s.stamp_ns[0]) / 1e9, s.q, s.dq, s.effort


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return states(tmp_path_factory.mktemp("clean"), "clean", [])


def test_bias_drift_and_a_stuck_joint(tmp_path, clean):
    t, q0, dq0, eff0 = clean
    _t, q, dq, eff = states(tmp_path, "bds", [
        {"kind": "sensor_bias", "q": [0.01, 0.0, 0.0], "dq": [0.0, 0.0, -0.1], "onset_s": 0.5},
        {"kind": "sensor_drift", "q_rate": [0.0, 0.02, 0.0], "onset_s": 0.5},
        {"kind": "sensor_stuck", "joints": [2], "onset_s": 1.0, "end_s": 1.5}])
    np.testing.assert_array_equal(eff, eff0)  # the arm did exactly the same
    on = t >= 0.5 - 1e-9
    np.testing.assert_allclose(q[:, 0] - q0[:, 0], np.where(on, 0.01, 0.0), atol=1e-12)
    np.testing.assert_allclose(q[:, 1] - q0[:, 1], np.where(on, 0.02 * (t - 0.5), 0.0), atol=1e-12)
    stuck = (t >= 1.0 - 1e-9) & (t < 1.5 - 1e-9)
    k = int(np.argmax(stuck))
    np.testing.assert_array_equal(q[stuck, 2], q0[k, 2])  # frozen at its value at the onset
    np.testing.assert_array_equal(dq[stuck, 2], dq0[k, 2] - 0.1)  # the bias came first in the list
    assert np.ptp(q0[stuck, 2]) > 1e-3  # while the joint itself moved
    free = ~stuck & on
    np.testing.assert_allclose(dq[free, 2] - dq0[free, 2], -0.1, atol=1e-12)


def test_noise_has_the_stated_spread_and_quantisation_the_encoders_step(tmp_path, clean):
    t, q0, dq0, _e = clean
    _t, q, dq, _ = states(tmp_path, "noise", [{"kind": "sensor_noise", "q_std": 0.001, "dq_std": [0.01, 0.02, 0.0]}])
    e, ed = q - q0, dq - dq0
    n = len(e)
    assert np.all(np.abs(e.mean(axis=0)) < 4 * 0.001 / np.sqrt(n))
    np.testing.assert_allclose(e.std(axis=0), 0.001, rtol=0.1)
    np.testing.assert_allclose(ed[:, :2].std(axis=0), [0.01, 0.02], rtol=0.1)
    assert np.all(ed[:, 2] == 0.0)
    _t, q, dq, _ = states(tmp_path, "quant", [{"kind": "encoder_quantization", "counts_per_rev": 4096}])
    step = 2 * np.pi / 4096
    np.testing.assert_allclose(q, np.round(q0 / step) * step, atol=1e-12)
    np.testing.assert_array_equal(dq, dq0)


def test_sensor_fault_fields_are_checked_against_the_robot():
    for fault, message in ((({"kind": "sensor_bias", "q": [0.1, 0.2]}), "disturbances.0.q has 2 values"),
                           ({"kind": "sensor_stuck", "joints": [3]}, "joints 0..2"),
                           ({"kind": "sensor_noise", "q_std": -1.0}, ">= 0")):
        with pytest.raises(ScenarioError, match=message):
            parse_scenario(yaml.safe_dump({**BASE, "disturbances": [fault]}), robots=load_robot)


def test_a_ramped_bias_grows_as_its_profile_says(tmp_path, clean):
    t, q0, _dq0, _e = clean
    _t, q, _dq, _ = states(tmp_path, "ramp", [{"kind": "sensor_bias", "q": 0.02, "onset_s": 0.5,
                                               "profile": {"kind": "ramp", "rise_s": 1.0}}])
    want = np.where(t >= 0.5 - 1e-9, 0.02 * np.minimum(1.0, (t - 0.5) / 1.0), 0.0)
    np.testing.assert_allclose(q - q0, np.repeat(want[:, None], 3, axis=1), atol=1e-12)


def test_a_delayed_sensor_reports_the_true_state_of_delay_s_ago(tmp_path, clean):
    t, q0, dq0, eff0 = clean
    _t, q, dq, eff = states(tmp_path, "delay", [{"kind": "sensor_delay", "delay_s": 0.03, "onset_s": 0.5,
                                                 "end_s": 1.5}])
    np.testing.assert_array_equal(eff, eff0)
    lag = 3  # 30 ms at 100 Hz: the clean run logged the very states the delayed one reports
    on = (t >= 0.5 - 1e-9) & (t < 1.5 - 1e-9)
    k = np.flatnonzero(on)
    np.testing.assert_array_equal(q[k], q0[k - lag])
    np.testing.assert_array_equal(dq[k], dq0[k - lag])
    np.testing.assert_array_equal(q[~on], q0[~on])
    assert np.max(np.abs(q[k] - q0[k])) > 1e-3  # and the arm moved enough for the lag to show


def test_a_delay_under_one_physics_step_is_refused():
    with pytest.raises(ScenarioError, match="under one physics step"):
        parse_scenario(yaml.safe_dump({**BASE, "disturbances": [{"kind": "sensor_delay", "delay_s": 1e-4}]}),
                       robots=load_robot)


def test_condition_onsets_fire_when_the_true_state_first_meets_them(tmp_path, clean):
    from harness.contract import vocabulary as vocab
    from harness.model.dynamics import ee_position, pin_robot

    t, q0, dq0, _e = clean  # the zero-torque arm falls the same whatever is measured: q0 is its true state
    pr = pin_robot(load_robot("serial_3r"))
    ee = np.array([ee_position(pr, q) for q in q0])
    point, r = ee[80] + [0.004, 0.0, -0.003], 0.01
    faults = [{"kind": "sensor_bias", "q": [0.01, 0.0, 0.0], "onset_s": 0.3,
               "onset_when": {"kind": "ee_near", "point": point.tolist(), "within_m": r}},
              {"kind": "sensor_drift", "q_rate": [0.0, 0.0, 0.05], "duration_s": 0.3,
               "onset_when": {"kind": "joint_speed", "joint": 1, "above_rad_s": 1.0}}]
    p = tmp_path / "when.yaml"
    p.write_text(yaml.safe_dump({**BASE, "name": "when", "disturbances": faults}))
    run = run_scenario(p, out=tmp_path / "runs")
    assert run.outcome == "finished", run.problems
    log = read_log(run.log_path)
    s = log.states
    t0 = s.stamp_ns[0]
    onsets = {e.detail: (e.stamp_ns - t0) / 1e9 for _t, _s, e in log.events if e.kind == vocab.DISTURBANCE_ONSET}
    near = np.linalg.norm(ee - point, axis=1) <= r
    fast = np.abs(dq0[:, 1]) > 1.0
    for kind, holds in (("sensor_bias", near), ("sensor_drift", fast)):
        k = int(np.argmax(holds))
        assert holds.any() and k > 0 and not holds[:k].any()
        # it fired within the control period before the first logged state that meets it (the plant checks
        # every physics step, the log has every tenth)
        assert t[k] - 0.01 < onsets[kind] <= t[k] + 1e-9, (kind, onsets[kind], t[k])
    on_bias, on_drift = onsets["sensor_bias"], onsets["sensor_drift"]
    np.testing.assert_allclose(s.q[:, 0] - q0[:, 0], np.where(t >= on_bias - 1e-9, 0.01, 0.0), atol=1e-12)
    drifting = (t >= on_drift - 1e-9) & (t < on_drift + 0.3 - 1e-9)
    np.testing.assert_allclose(s.q[:, 2] - q0[:, 2], np.where(drifting, 0.05 * (t - on_drift), 0.0), atol=1e-12)
    assert drifting.sum() == 30 and on_bias > 0.3


def test_a_condition_onset_takes_a_duration_not_an_end():
    for extra, message in (({"end_s": 1.0}, "end_s is for time onsets"), ({}, None)):
        fault = {"kind": "sensor_bias", "q": 0.01, "onset_when": {"kind": "joint_speed", "joint": 0,
                                                                  "above_rad_s": 1.0}, **extra}
        text = yaml.safe_dump({**BASE, "disturbances": [fault]})
        if message is None:
            parse_scenario(text, robots=load_robot)
        else:
            with pytest.raises(ScenarioError, match=message):
                parse_scenario(text, robots=load_robot)
    for fault, message in (({"kind": "sensor_bias", "q": 0.01, "duration_s": 1.0}, "duration_s is for onset_when"),
                           ({"kind": "sensor_bias", "q": 0.01, "onset_when": {"kind": "joint_speed", "joint": 3,
                                                                              "above_rad_s": 1.0}},
                            "onset_when.joint 3: robot serial_3r has joints 0..2"),
                           ({"kind": "sensor_bias", "q": 0.01, "onset_when": {"kind": "ee_near", "point": [0, 0, 0],
                                                                              "within_m": 0}},
                            "disturbances.0.onset_when.within_m: Input should be greater than 0")):
        with pytest.raises(ScenarioError, match=message):
            parse_scenario(yaml.safe_dump({**BASE, "disturbances": [fault]}), robots=load_robot)
