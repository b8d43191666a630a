"""Scenario files: bad input is a clear error naming file and field, never a traceback."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harness.scenario import ScenarioError, load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parent.parent
# scenario files, not suite lists (those have a top-level list of scenarios)
SCENARIOS = [p for p in sorted((ROOT / "scenarios").rglob("*.yaml"))
             if isinstance(yaml.safe_load(p.read_text()), dict) and "path" in yaml.safe_load(p.read_text())]
BASE = yaml.safe_load((ROOT / "scenarios/computed_torque.yaml").read_text())


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.name)
def test_every_shipped_scenario_loads(path):
    sc = load_scenario(path)
    assert sc.n_steps > 0


@pytest.mark.parametrize(
    "change, field, reason",
    [
        ({"robot": "ur5"}, "robot", "unknown robot 'ur5'"),
        ({"duration_s": -1}, "duration_s", "greater than 0"),
        ({"control_rate_hz": 300}, "(top level)", "whole multiple"),
        ({"clock": "fast"}, "clock", "'lockstep' or 'realtime'"),
        ({"typo_field": 1}, "typo_field", "Extra inputs are not permitted"),
        ({"path": {"kind": "hypotrochoid", "c": -0.1}}, "path.c", "greater than 0"),
        ({"path": {"kind": "spiral"}}, "path", "spiral"),
        ({"disturbances": [{"kind": "joint_torque", "torque": [1, 2]}]}, "(top level)", "disturbances.0.torque has 2 values"),
        ({"disturbances": [{"kind": "actuator_fault", "onset_s": 3, "end_s": 1}]}, "disturbances.0", "end_s"),
        ({"jitter": {"state_drop_probability": 1.5}}, "jitter.state_drop_probability", "less than 1"),
        ({"controller": {"kind": "computed_torque", "kp": 0}}, "controller.kp", "greater than 0"),
    ],
)
def test_bad_fields_name_file_field_and_reason(tmp_path, change, field, reason):
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump({**BASE, **change}))
    with pytest.raises(ScenarioError) as e:
        load_scenario(p)
    msg = str(e.value)
    assert str(p) in msg and f"field {field}" in msg and reason in msg, msg


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "missing.yaml")
    p = tmp_path / "x.yaml"
    p.write_text("name: [unclosed\n")
    with pytest.raises(ScenarioError, match="not valid YAML"):
        load_scenario(p)
    p.write_text("- a list\n")
    with pytest.raises(ScenarioError, match="mapping"):
        load_scenario(p)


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
        parse_scenario(text, "mutant.yaml")
    except ScenarioError as exc:
        assert str(exc).startswith("mutant.yaml")
