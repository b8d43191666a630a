"""The plant's physics: each disturbance does what the paper's definition says, checked with pinocchio."""

from __future__ import annotations

import numpy as np
import pytest

from harness.contract.scenario import ActuatorFault, EndEffectorForce, Jitter, JointTorque, Latency
from harness.model.dynamics import ee_jacobian, forward_dynamics, pin_robot
from harness.model.robots import load_robot
from plant_sim.jitter import JitterModel
from plant_sim.physics import ArmPhysics

Q = np.array([0.3, -0.9, 1.2])
DQ = np.array([0.2, -0.1, 0.3])
U = np.array([1.0, 4.0, -2.0])


def acceleration_after_one_step(disturbances, u=U):
    robot = load_robot("serial_3r")
    ph = ArmPhysics(robot, 1000.0, disturbances)
    ph.reset(Q, DQ)
    ph.step(u)
    return (ph.dq - DQ) / ph.dt, pin_robot(robot)


@pytest.mark.parametrize(
    "dist, tau_total",
    [
        ([], lambda pr: U),
        ([ActuatorFault(gain=-0.6)], lambda pr: 0.4 * U),
        ([JointTorque(torque=[10, 10, 10])], lambda pr: U + 10),
        ([EndEffectorForce(force=(20, 20, 20))], lambda pr: U + ee_jacobian(pr, Q).T @ np.array([20.0, 20, 20])),
        ([ActuatorFault(gain=-0.6), JointTorque(torque=10.0)], lambda pr: 0.4 * U + 10),
    ],
)
def test_disturbances_enter_as_defined(dist, tau_total):
    acc, pr = acceleration_after_one_step(dist)
    expected = forward_dynamics(pr, Q, DQ, tau_total(pr))
    # semi-implicit Euler: one 1 ms step's velocity change is the acceleration at the start state
    np.testing.assert_allclose(acc, expected, rtol=1e-6, atol=1e-6)


def test_disturbance_waits_for_its_onset_and_reports_it():
    robot = load_robot("serial_3r")
    ph = ArmPhysics(robot, 1000.0, [JointTorque(torque=5.0, onset_s=0.002)])
    ph.reset(Q, DQ)
    onsets = [ph.step(U).onsets for _ in range(4)]
    assert onsets == [[], [], ["joint_torque"], []]


def test_clamp_to_torque_limits():
    robot = load_robot("serial_3r")
    ph = ArmPhysics(robot, 1000.0, [])
    ph.reset(Q, DQ)
    rep = ph.step(np.array([80.0, -80.0, 1.0]))
    assert rep.clamped and np.array_equal(ph.applied, [50.0, -50.0, 1.0])


def test_jitter_is_seeded_and_has_the_configured_distribution():
    spec = Jitter(state_latency=Latency(constant_ms=2, random_ms=4), state_drop_probability=0.1)
    a, b = JitterModel(spec, 7), JitterModel(spec, 7)
    la = np.array([a.state_latency.sample_ns() for _ in range(4000)]) / 1e6
    lb = np.array([b.state_latency.sample_ns() for _ in range(4000)]) / 1e6
    assert np.array_equal(la, lb)
    assert la.min() >= 2.0 and la.max() <= 6.0 and abs(la.mean() - 4.0) < 0.1
    drops = np.mean([a.drop_state(0.0) for _ in range(4000)])
    assert abs(drops - 0.1) < 0.02
    assert JitterModel(spec, 8).state_latency.sample_ns() != JitterModel(spec, 7).state_latency.sample_ns()
