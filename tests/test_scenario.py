"""Scenario files: bad input is a clear error naming file and field, never a traceback."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harness.contract.controllers import UnresolvedController, controller_kinds
from harness.contract.errors import ScenarioError
from harness.contract.scenario import load_scenario, parse_scenario
from harness.model.robots import load_robot

ROOT = Path(__file__).resolve().parent.parent
# scenario files, not suite lists (those have a top-level list of scenarios)
SCENARIOS = [p for p in sorted((ROOT / "scenarios").rglob("*.yaml"))
             if isinstance(yaml.safe_load(p.read_text()), dict) and "path" in yaml.safe_load(p.read_text())]
BASE = yaml.safe_load((ROOT / "scenarios/computed_torque.yaml").read_text())


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.name)
def test_every_shipped_scenario_loads(path):
    sc = load_scenario(path, robots=load_robot)
    assert sc.n_steps > 0


@pytest.mark.parametrize(
    "change, field, reason",
    [
        ({"robot": "ur5"}, "robot", "unknown robot 'ur5'"),
        ({"duration_s": -1}, "duration_s", "greater than 0"),
        ({"control_rate_hz": 300}, "(top level)", "whole multiple"),
        ({"clock": "fast"}, "clock", "'lockstep' or 'realtime'"),
        ({"typo_field": 1}, "typo_field", "Extra inputs are not permitted"),
        ({"path": {"kind": "hypotrochoid", "c": -0.1}}, "path.c", "must be positive"),
        ({"path": {"kind": "spiral"}}, "path", "spiral"),
        ({"disturbances": [{"kind": "joint_torque", "torque": [1, 2]}]}, "(top level)", "disturbances.0.torque has 2 values"),
        ({"disturbances": [{"kind": "joint_torque", "torque": "20 Nm"}]}, "disturbances.0.torque",
         "'20 Nm' is neither a number nor a share such as 20% (of the arm's smallest joint torque limit)"),
        ({"path": {"kind": "hypotrochoid", "c": "4 percent"}}, "path.c", "share such as 20% (of the arm's reach)"),
        ({"path": {"kind": "hypotrochoid", "c": "0%"}}, "path.c", "must be positive"),
        ({"disturbances": [{"kind": "actuator_fault", "onset_s": 3, "end_s": 1}]}, "disturbances.0", "end_s"),
        ({"jitter": {"state_drop_probability": 1.5}}, "jitter.state_drop_probability", "less than 1"),
        ({"controller": {"kind": "computed_torque", "kp": 0}}, "controller.kp", "greater than 0"),
        # no number is infinite or NaN: each of these once crashed the plant or reset MuJoCo silently
        ({"watchdog_ms": float("inf")}, "watchdog_ms", "finite number"),
        ({"lockstep_timeout_s": float("inf")}, "lockstep_timeout_s", "finite number"),
        ({"jitter": {"state_latency": {"constant_ms": float("inf")}}}, "jitter.state_latency.constant_ms", "finite number"),
        ({"disturbances": [{"kind": "joint_torque", "torque": float("nan")}]}, "disturbances.0.torque", "finite number"),
        ({"disturbances": [{"kind": "ee_force", "force": [0, float("inf"), 0]}]}, "disturbances.0.force.1", "finite number"),
        ({"controller": {"kind": "computed_torque", "kp": float("inf")}}, "controller.kp", "finite number"),
        # no wait longer than a timer holds (threading.TIMEOUT_MAX): lockstep_timeout_s 1e10 overflowed in the plant
        ({"lockstep_timeout_s": 1e10}, "lockstep_timeout_s", "less than or equal to 86400"),
        ({"watchdog_ms": 1e12}, "watchdog_ms", "less than or equal to 86400000"),
        ({"controller": {"kind": "external", "external_timeout_s": 1e10}}, "controller.external_timeout_s",
         "less than or equal to 86400"),
        ({"jitter": {"partitions": [{"onset_s": 1, "duration_s": 1e12}]}}, "jitter.partitions.0.duration_s",
         "less than or equal to 86400"),
        ({"criteria": [{"metric": "ee_error", "success": "<= 5 mm", "window": {"for_s": 1, "eventually_within_s": 2}}]},
         "criteria.0.window", "not under for_s"),
        ({"criteria": [{"metric": "ee_error", "success": "<= 5 mm", "window": {"after": 0, "delay_s": 1}}],
          "disturbances": [{"kind": "joint_torque", "onset_s": 9.5}]}, "(top level)", "starts at 10.5 s at the earliest"),
    ],
)
def test_bad_fields_name_file_field_and_reason(tmp_path, change, field, reason):
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump({**BASE, **change}))
    with pytest.raises(ScenarioError) as e:
        load_scenario(p, robots=load_robot)
    msg = str(e.value)
    assert str(p) in msg and f"field {field}" in msg and reason in msg, msg


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "missing.yaml")
    p = tmp_path / "x.yaml"
    p.write_text("name: [unclosed\n")
    with pytest.raises(ScenarioError, match="not valid YAML"):
        load_scenario(p, robots=load_robot)
    p.write_text("- a list\n")
    with pytest.raises(ScenarioError, match="mapping"):
        load_scenario(p, robots=load_robot)


yaml_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=True) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=6,
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(sorted(BASE) + ["path.kind", "path.c", "path.centre", "disturbances", "jitter", "checks", "extra"]),
       yaml_values)
def test_any_mutation_is_valid_or_a_scenario_error(field, value):
    data = yaml.safe_load(yaml.safe_dump(BASE))
    if field.startswith("path."):
        data["path"][field[5:]] = value
    else:
        data[field] = value
    try:
        text = yaml.safe_dump(data)
    except yaml.YAMLError:
        return
    try:
        parse_scenario(text, "mutant.yaml", robots=load_robot)
    except ScenarioError as exc:
        assert str(exc).startswith("mutant.yaml")


def test_robot_facts_are_checked_only_with_a_robot_catalogue():
    text = yaml.safe_dump({**BASE, "robot": "ur5"})
    with pytest.raises(ScenarioError, match="field robot: .*unknown robot 'ur5'"):
        parse_scenario(text, "r.yaml", robots=load_robot)
    assert parse_scenario(text, "r.yaml").robot == "ur5"  # the schema alone knows no robots (harness.contract)


def test_controller_kinds_come_from_the_registry_and_a_plant_can_leave_them_unresolved():
    assert {"computed_torque", "excitation", "zero_torque", "koopman_mpc"} <= set(controller_kinds())
    text = yaml.safe_dump({**BASE, "controller": {"kind": "no_such_kind", "gain": 3}})
    with pytest.raises(ScenarioError) as e:
        parse_scenario(text, "c.yaml")
    assert "field controller: " in str(e.value) and "koopman_mpc" in str(e.value)  # names the known kinds
    sc = parse_scenario(text, "c.yaml", resolve_controller=False)
    assert isinstance(sc.controller, UnresolvedController) and sc.controller.kind == "no_such_kind"
    assert sc.model_dump(mode="json")["controller"] == {"kind": "no_such_kind", "gain": 3}


def test_a_controller_file_is_relative_to_the_scenario_and_must_exist(tmp_path):
    (tmp_path / "m.npz").write_bytes(b"x")
    p = tmp_path / "k.yaml"
    p.write_text(yaml.safe_dump({**BASE, "controller": {"kind": "koopman_mpc", "model": "m.npz"}}))
    assert load_scenario(p).controller.model == str((tmp_path / "m.npz").resolve())
    p.write_text(yaml.safe_dump({**BASE, "controller": {"kind": "koopman_mpc", "model": "gone.npz"}}))
    with pytest.raises(ScenarioError, match="field controller.model: no file at"):
        load_scenario(p)


def test_the_default_watchdog_is_a_number_of_control_periods_never_under_the_floor():
    from harness.contract.scenario import WATCHDOG_MIN_MS, WATCHDOG_PERIODS

    for rate, want in ((100, 50.0), (200, 25.0), (1000, 20.0)):
        sc = parse_scenario(yaml.safe_dump({**BASE, "control_rate_hz": rate}))
        assert sc.watchdog_ms is None and sc.watchdog_limit_ms == want
        assert want == max(WATCHDOG_PERIODS * 1e3 / rate, WATCHDOG_MIN_MS)
    assert parse_scenario(yaml.safe_dump({**BASE, "watchdog_ms": 7})).watchdog_limit_ms == 7
