"""Every kind of fault has its one effect (harness.model.faults), and the plant and the feasibility check go by it.

The kinds are read off the scenario's disturbance union itself, so a kind added to the contract without an
effect, or without an example below, fails here. Each example is run through the sim plant's own physics and
sensors (real MuJoCo) and the feasibility check, against the same run without it: a kind changes exactly the
parts it acts in (the arm's motion, the measured state, the command the reference needs), and only from its
onset; what each change is, to the number, is tests/test_plant_faults.py's, test_actuator_faults.py's,
test_sensor_faults.py's and test_feasibility.py's.
"""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np
import pytest
import yaml

from harness.contract.scenario import DisturbanceSpec, _Disturbance, parse_scenario
from harness.model.faults import EFFECTS, fault_effects, steady_push
from harness.model.feasibility import needed_commands
from harness.model.reference import compute_reference
from harness.model.robots import load_robot
from plant_sim.physics import ArmPhysics
from plant_sim.sensors import SensorModel

KINDS = get_args(get_args(DisturbanceSpec)[0])  # the union's members
MOTION, MEASURED, NEED = "motion", "measured", "need"
ONSET_S = 0.05  # the plant's examples' onset (the physics: 1 kHz)
NEED_ONSET_S = 0.2  # the feasibility's (the reference: 100 Hz)

# one fault of each kind, and the parts it shows in
EXAMPLES = {
    "actuator_fault": ({"gain": -0.5}, {MOTION, NEED}),
    "torque_limit": ({"tau_max": [1.0, 50.0, 50.0]}, {MOTION, NEED}),
    "dead_joint": ({"joints": [1]}, {MOTION, NEED}),
    "torque_ripple": ({"amplitude": 0.5, "cycles_per_rev": 6}, {MOTION, NEED}),
    "backlash": ({"width_rad": 0.05}, {MOTION}),  # the need: a gap costs time, not torque
    "joint_torque": ({"torque": 2.0}, {MOTION, NEED}),
    "ee_force": ({"force": [5.0, 0.0, -5.0]}, {MOTION, NEED}),
    "payload": ({"mass": 0.5, "com": [0.02, 0.0, 0.0]}, {MOTION, NEED}),
    "joint_damping": ({"damping": 0.5}, {MOTION, NEED}),
    "coulomb_friction": ({"torque": 0.5}, {MOTION, NEED}),
    "sensor_noise": ({"q_std": 0.01, "dq_std": 0.1}, {MEASURED}),
    "sensor_bias": ({"q": 0.01}, {MEASURED}),
    "sensor_drift": ({"q_rate": 0.1}, {MEASURED}),
    "sensor_stuck": ({"joints": [0]}, {MEASURED}),
    "encoder_quantization": ({"counts_per_rev": 64}, {MEASURED}),
    "sensor_delay": ({"delay_s": 0.01}, {MEASURED}),
}

ROBOT = load_robot("serial_3r")
Q, DQ = np.array([0.3, 0.8, -0.6]), np.array([0.5, -0.3, 0.2])
STEPS = 200
NEED_BASE = {"name": "f", "robot": "serial_3r", "duration_s": 0.6, "control_rate_hz": 100, "checks": {},
             "controller": {"kind": "computed_torque", "kp": 400, "kd": 40}, "allow_infeasible": True,
             "path": {"kind": "joint_sine", "amp": 0.3, "freq_hz": 1.0}}


def kind_of(cls: type) -> str:
    return cls.model_fields["kind"].default


def fault(kind: str, onset_s: float) -> dict:
    return {"kind": kind, "onset_s": onset_s, **EXAMPLES[kind][0]}


def plant(faults: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The sim plant's physics and sensors under ``faults``: the true (q, dq) after each physics step, and the
    true and the measured one every 10 steps. The command turns round every 20 steps (a backlash shows at a
    reversal), over the lowered limit on joint 0."""
    arm = ArmPhysics(ROBOT, 1000.0, faults)
    sensors = SensorModel(faults, ROBOT, 0, 1000.0, arm.fired)
    arm.reset(Q, DQ)
    true, sampled, measured = [], [], []
    for k in range(STEPS):
        if sensors.delayed:
            sensors.record(arm.q, arm.dq)
        arm.step(np.array([3.0, 4.0, 1.0]) * (1 if k // 20 % 2 == 0 else -1))
        true.append(np.r_[arm.q, arm.dq])
        if k % 10 == 9:
            sampled.append(true[-1])
            measured.append(np.r_[sensors.measure(round(arm.time * 1e9) / 1e9, arm.q, arm.dq)])
    return np.array(true), np.array(sampled), np.array(measured)


def needs(faults: list, ref=None):
    sc = parse_scenario(yaml.safe_dump({**NEED_BASE, "disturbances": faults}), robots=load_robot)
    ref = compute_reference(sc) if ref is None else ref
    n = needed_commands(sc, ROBOT, ref)
    return np.concatenate([n.torque, n.gain, n.limit, n.command], axis=1), ref


def test_every_kind_of_the_scenarios_union_has_its_effect_and_an_example_here():
    kinds = [kind_of(cls) for cls in KINDS]
    assert [k for k in kinds if k not in EFFECTS] == [], "kinds without an effect in harness.model.faults"
    assert all(EFFECTS[kind_of(cls)].SPEC is cls for cls in KINDS)
    assert sorted(EFFECTS) == sorted(kinds), "effects of kinds the scenario does not have"
    assert sorted(EXAMPLES) == sorted(kinds), "kinds without an example in this test"


@pytest.fixture(scope="module")
def clean():
    true, sampled, measured = plant([])
    need, ref = needs([])
    return true, sampled, measured, need, ref


@pytest.mark.parametrize("kind", sorted(EXAMPLES))
def test_each_kind_changes_the_parts_it_acts_in_from_its_onset_and_nothing_else(kind, clean):
    parts = EXAMPLES[kind][1]
    sc = parse_scenario(yaml.safe_dump({**NEED_BASE, "disturbances": [fault(kind, ONSET_S)]}), robots=load_robot)
    true0, _sampled0, _measured0, need0, ref = clean
    true, sampled, measured = plant(sc.disturbances)
    before = int(round(ONSET_S * 1000))  # physics steps before the onset
    assert true[:before].tobytes() == true0[:before].tobytes()
    assert (not np.array_equal(true, true0)) == (MOTION in parts), f"{kind}: the arm's motion"
    early = int(ONSET_S * 100) - 1  # samples before the onset
    assert measured[:early].tobytes() == sampled[:early].tobytes()
    assert (not np.array_equal(measured, sampled)) == (MEASURED in parts), f"{kind}: the measured state"
    need, _ = needs([fault(kind, NEED_ONSET_S)], ref)
    k = int(round(NEED_ONSET_S * 100))  # reference instants before the onset
    assert np.array_equal(need[:k], need0[:k], equal_nan=True)
    assert (not np.array_equal(need, need0, equal_nan=True)) == (NEED in parts), f"{kind}: the feasibility need"


class Unheard(_Disturbance):
    kind: Literal["unheard"] = "unheard"


def test_a_kind_without_an_effect_is_an_error_where_the_effects_are_made_not_a_fault_that_does_nothing():
    for make in (lambda: fault_effects([Unheard()], ROBOT, 1000.0), lambda: ArmPhysics(ROBOT, 1000.0, [Unheard()]),
                 lambda: SensorModel([Unheard()], ROBOT, 0)):
        with pytest.raises(LookupError, match="disturbances.0: kind 'unheard' .* has no effect in harness.model"):
            make()


def test_the_observer_check_asks_the_effect_whether_a_push_is_constant():
    # a joint torque pushes the same once it acts; an end-effector force's joint torques move with the arm
    assert steady_push("joint_torque") and not steady_push("ee_force") and not steady_push("payload")
    assert not steady_push("not a kind")  # a log's word, judged: never an error
