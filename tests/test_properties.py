"""Property-based tests (hypothesis): generated scenarios through the real processes, and invalid ones.

Valid scenarios (path kind, size and centre inside the 3R arm's reach, a disturbance of any kind, magnitude
and onset, timing jitter) run for a short lockstep stretch; every run must leave a log whose harness
properties hold (finite commands, no unexplained sequence gaps, latency within the deadline) and that
audits bit for bit. Invalid ones must be refused with a ScenarioError naming the field.

Example counts: small by default; ``HIL_HYPOTHESIS_PROFILE=deep`` (``make test-deep``) runs many more.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller.process import recompute_commands
from harness.contract.errors import ScenarioError
from harness.contract.scenario import parse_scenario
from harness.evaluate.audit import audit_log
from harness.evaluate.checks import check_log
from harness.log.reader import read_log
from harness.model.robots import load_robot
from harness.run.runner import run_scenario

_DEEP = os.environ.get("HIL_HYPOTHESIS_PROFILE") == "deep"
settings.register_profile("hil-runs", max_examples=25 if _DEEP else 3, deadline=None, derandomize=not _DEEP,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
settings.register_profile("hil-schema", max_examples=300 if _DEEP else 40, deadline=None, derandomize=not _DEEP)
RUNS = settings.get_profile("hil-runs")
SCHEMA = settings.get_profile("hil-schema")

CENTRE = (0.55, 0.0, 0.25)  # well inside the 3R arm's 0.99 m reach (scenarios/default.yaml)


def _figure(kind: str):
    return st.fixed_dictionaries({
        "kind": st.just(kind),
        "c": st.floats(0.005, 0.04),
        "period_s": st.floats(4.0, 12.0),
        "centre": st.tuples(*(st.floats(c - 0.05, c + 0.05) for c in CENTRE)).map(list),
        "plane": st.sampled_from(["xy", "xz", "yz"]),
    })


paths = st.one_of(
    *(_figure(k) for k in ("hypotrochoid", "petal", "tricuspid")),
    _figure("helix").map(lambda d: {**d, "pitch": 0.02}),
    st.just({"kind": "hold"}),
    st.fixed_dictionaries({"kind": st.just("joint_sine"), "amp": st.floats(0.0, 0.2), "freq_hz": st.floats(0.1, 1.0)}),
)
onset = st.floats(0.0, 0.4)
disturbances = st.one_of(
    st.just([]),
    st.builds(lambda g, t: [{"kind": "actuator_fault", "gain": g, "onset_s": t}], st.floats(-0.6, 0.3), onset),
    st.builds(lambda v, t: [{"kind": "joint_torque", "torque": v, "onset_s": t}], st.floats(-5.0, 5.0), onset),
    st.builds(lambda f, t: [{"kind": "ee_force", "force": f, "onset_s": t}],
              st.tuples(*(st.floats(-10.0, 10.0) for _ in range(3))).map(list), onset),
)
latency = st.fixed_dictionaries({"constant_ms": st.floats(0.0, 3.0), "random_ms": st.floats(0.0, 3.0),
                                 "distribution": st.sampled_from(["uniform", "exponential"])})
jitter = st.fixed_dictionaries({"state_latency": latency, "command_latency": latency,
                                "state_drop_probability": st.floats(0.0, 0.1),
                                "command_drop_probability": st.floats(0.0, 0.1)})


@st.composite
def valid_scenarios(draw) -> dict:
    return {
        "name": "prop",
        "robot": "serial_3r",
        "clock": "lockstep",
        "duration_s": draw(st.sampled_from([0.3, 0.5, 1.0])),
        "control_rate_hz": draw(st.sampled_from([100, 200, 250])),
        "seed": draw(st.integers(0, 2**16)),
        "controller": {"kind": "computed_torque"},
        "path": draw(paths),
        "disturbances": draw(disturbances),
        "jitter": draw(jitter),
        "watchdog_ms": 50,  # the latency deadline: above the 12 ms the jitter can add at most (+ exponential tails)
        "checks": {},
    }


@RUNS
@given(data=valid_scenarios())
def test_generated_scenarios_run_and_leave_a_log_that_checks_and_audits(data):
    with tempfile.TemporaryDirectory() as tmp:
        sc = Path(tmp) / "prop.yaml"
        sc.write_text(yaml.safe_dump(data))
        r = run_scenario(sc, out=tmp)
        assert r.outcome == "finished" and not r.problems, r.problems
        log = read_log(r.log_path)
        res = {c.name: c for c in check_log(log)}
        for rule in ("commands_finite", "sequence"):
            assert res[rule].verdict == "pass", res[rule].line()
        # exponential latency has no bound: the deadline rule may fire, but it must name the late command
        assert res["latency"].verdict == "pass" or res["latency"].where.startswith("command seq"), res["latency"].line()
        rep = audit_log(r.log_path, recompute=recompute_commands)
        assert rep.passed, str(rep)
        assert rep.item("commands").verdict == "pass"


# ------------------------------------------------------------------ invalid scenarios


BASE = {"name": "bad", "path": {"kind": "hypotrochoid", "c": 0.05, "centre": list(CENTRE)}}

# (field as the error names it, a way to break it)
BREAKERS = [
    ("duration_s", lambda d, v: d.update(duration_s=-abs(v) - 0.001)),
    ("control_rate_hz", lambda d, v: d.update(control_rate_hz=0)),
    ("seed", lambda d, v: d.update(seed=-1 - int(abs(v)))),
    ("robot", lambda d, v: d.update(robot=f"robot_{int(abs(v))}")),
    ("path.c", lambda d, v: d["path"].update(c=-abs(v))),
    ("path.plane", lambda d, v: d["path"].update(plane="xw")),
    ("path", lambda d, v: d.update(path={"kind": "spiral"})),  # the message names the tag and the kinds
    ("jitter.state_drop_probability", lambda d, v: d.update(jitter={"state_drop_probability": 1.0 + abs(v)})),
    ("jitter.command_latency.constant_ms", lambda d, v: d.update(jitter={"command_latency": {"constant_ms": -abs(v) - 1}})),
    ("disturbances.0.gain", lambda d, v: d.update(disturbances=[{"kind": "actuator_fault", "gain": 1.5 + abs(v)}])),
    ("disturbances.0", lambda d, v: d.update(disturbances=[{"kind": "joint_torque", "onset_s": 2.0, "end_s": 1.0}])),
    ("disturbances.0.onset_s", lambda d, v: d.update(disturbances=[{"kind": "ee_force", "onset_s": -abs(v) - 1}])),
    ("watchdog_ms", lambda d, v: d.update(watchdog_ms=0)),
    ("checks.ee_rmse_max_m", lambda d, v: d.update(checks={"ee_rmse_max_m": -abs(v)})),
    ("colour", lambda d, v: d.update(colour="red")),
]


@SCHEMA
@given(which=st.sampled_from(BREAKERS), v=st.floats(0.0, 100.0))
def test_invalid_scenarios_are_refused_naming_the_field(which, v):
    field, breaker = which
    data = yaml.safe_load(yaml.safe_dump(BASE))
    breaker(data, v)
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(yaml.safe_dump(data), "gen.yaml", robots=load_robot)
    msg = str(exc.value)
    assert msg.startswith("gen.yaml:") and f"field {field}" in msg, msg


@SCHEMA
@given(data=valid_scenarios())
def test_generated_valid_scenarios_validate(data):
    parse_scenario(yaml.safe_dump(data), "gen.yaml", robots=load_robot)
