"""The plant's physics: each disturbance does what the paper's definition says, checked with pinocchio."""

from __future__ import annotations

import numpy as np
import pytest

from harness.contract.scenario import (
    ActuatorFault,
    CoulombFriction,
    DeadJoint,
    EndEffectorForce,
    Jitter,
    JointDamping,
    JointSpeed,
    JointTorque,
    Latency,
    Payload,
    Ramp,
    TorqueLimit,
    TorqueRipple,
)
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
        # a share of the smallest torque limit, on every joint
        ([JointTorque(torque="20%")], lambda pr: U + 0.2 * np.min(pr.robot.tau_max)),
    ],
)
def test_disturbances_enter_as_defined(dist, tau_total):
    acc, pr = acceleration_after_one_step(dist)
    expected = forward_dynamics(pr, Q, DQ, tau_total(pr))
    # semi-implicit Euler: one 1 ms step's velocity change is the acceleration at the start state
    np.testing.assert_allclose(acc, expected, rtol=1e-6, atol=1e-6)


def test_an_end_effector_force_pushes_through_the_jacobian_of_each_steps_own_pose():
    """200 steps under d3, all but its onset's in one MuJoCo call: every step gets J(q)^T F at the pose it
    starts from, as a loop that computes the Jacobian afresh before each step and applies it by hand does (to
    1e-12: the sums' order differs). A Jacobian a step late (from the kinematics the step before left, as the
    plant once took it) ends 0.17 rad away here, the arm swinging at up to 28 rad/s."""
    import mujoco

    robot = load_robot("serial_3r")
    f = np.array([20.0, -15.0, 30.0])
    ph = ArmPhysics(robot, 1000.0, [EndEffectorForce(force=tuple(f))])
    ph.reset(Q, DQ)
    assert ph.step(U).onsets == ["ee_force"] and ph.steady(199)
    ph.step(U, n=199)
    m = mujoco.MjModel.from_xml_path(str(robot.model_path))
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = Q, DQ
    site, jac = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, robot.ee_frame), np.zeros((3, m.nv))
    for _ in range(200):
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, jac, None, site)
        d.ctrl[:], d.qfrc_applied[:] = U, f @ jac
        mujoco.mj_step(m, d)
    np.testing.assert_allclose(ph.q, d.qpos, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ph.dq, d.qvel, rtol=0, atol=1e-12)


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


STEADY_CASES = {
    "none": [],
    "d1 from 4.5 ms": [ActuatorFault(gain=-0.6, onset_s=0.0045)],
    "d2 until 12 ms": [JointTorque(torque=[10, 10, 10], end_s=0.012)],
    "limit, dead joint, payload, damping, friction": [
        TorqueLimit(tau_max=[20, 20, 3]), DeadJoint(joints=[2], onset_s=0.007), Payload(mass=0.5),
        JointDamping(damping=0.3), CoulombFriction(torque=0.2, onset_s=0.013)],
    "ramp (not steady)": [JointTorque(torque=2.0, profile=Ramp(rise_s=0.01))],
    "d3 (MuJoCo's own Jacobian at every step)": [EndEffectorForce(force=(20, 20, 20), onset_s=0.004)],
    "d3 ramp (not steady)": [EndEffectorForce(force=(20, 20, 20), profile=Ramp(rise_s=0.01))],
    "ripple (not steady)": [TorqueRipple(amplitude=0.5, cycles_per_rev=6)],
    "watched onset": [ActuatorFault(gain=-0.5, onset_when=JointSpeed(joint=0, above_rad_s=0.5))],
}


@pytest.mark.parametrize("case", STEADY_CASES)
def test_steady_steps_in_one_call_are_the_steps_one_by_one_bit_for_bit(case):
    """Ten 1 ms steps under one command: where ArmPhysics.steady says the inputs are the same, one MuJoCo call
    of n steps; else one by one. Both runs end in the same state to the last bit, and report the same onsets and
    clamping; the cases marked not steady are never fused."""
    robot = load_robot("serial_3r")
    one, fused = (ArmPhysics(robot, 1000.0, STEADY_CASES[case]) for _ in range(2))
    for ph in (one, fused):
        ph.reset(Q, DQ)
    u = np.array([30.0, 4.0, -2.0])  # the first joint over the torque limit: clamped on every step
    reports_one, reports_fused, calls = [], [], 0
    for period in range(3):
        for _ in range(10):
            r = one.step(u)
            reports_one.append((r.clamped, tuple(r.onsets)))
        j = 0
        while j < 10:
            n = 10 - j if fused.steady(10 - j) else 1
            r = fused.step(u, n=n)
            reports_fused += [(r.clamped, tuple(r.onsets))] + [(r.clamped, ())] * (n - 1)
            calls += 1
            j += n
    assert one.q.tobytes() == fused.q.tobytes() and one.dq.tobytes() == fused.dq.tobytes()
    assert one.time == fused.time and reports_one == reports_fused
    if "not steady" in case:
        assert calls == 30
    else:
        assert calls < 30  # a fault starting or ending inside a period, or a watched condition, splits it
