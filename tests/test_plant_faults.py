"""Faults that change the arm itself (a payload, viscous joint friction) and the time profiles of loads.

Checked on plant_sim's physics (MuJoCo) against pinocchio with the same change made to its own model:
the acceleration of one physics step from a given state.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import yaml

from harness.contract.errors import ScenarioError
from harness.contract.scenario import parse_scenario
from harness.model.dynamics import ee_jacobian, forward_dynamics, gravity, pin_robot
from harness.model.robots import load_robot
from plant_sim.physics import ArmPhysics

BASE = {"name": "p", "robot": "serial_3r", "controller": {"kind": "zero_torque"}, "path": {"kind": "hold"}}
Q, DQ = np.array([0.3, 0.8, -0.6]), np.array([0.4, -0.7, 1.1])


def first_step_acceleration(faults: list[dict], q=Q, dq=DQ, steps_before: int = 0) -> np.ndarray:
    sc = parse_scenario(yaml.safe_dump({**BASE, "disturbances": faults}), robots=load_robot)
    arm = ArmPhysics(load_robot("serial_3r"), sc.physics_rate_hz, sc.disturbances)
    arm.reset(q, dq)
    v0 = arm.dq.copy()
    arm.step(np.zeros(3))
    return (arm.dq - v0) / arm.dt  # Euler: the step's acceleration


def test_a_payload_moves_like_pinocchios_arm_with_the_same_body_added():
    payload = {"kind": "payload", "mass": 0.5, "com": [0.02, 0.0, 0.01], "inertia": [1e-3, 2e-3, 3e-3]}
    got = first_step_acceleration([payload])
    robot = load_robot("serial_3r")
    pr = pin_robot(robot)
    model = pin.Model(pr.model)  # a copy: the body goes on the joint that carries the end effector
    frame = model.frames[pr.ee_frame_id]
    body = pin.Inertia(0.5, np.array([0.02, 0.0, 0.01]), np.diag([1e-3, 2e-3, 3e-3]))
    model.inertias[frame.parentJoint] = model.inertias[frame.parentJoint] + frame.placement.act(body)
    want = pin.aba(model, model.createData(), Q, DQ, np.zeros(3))
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)
    assert np.max(np.abs(got - first_step_acceleration([]))) > 0.1  # and it does change the motion


def test_joint_damping_is_a_viscous_torque_integrated_as_mujocos_euler_does():
    b = np.array([0.05, 0.02, 0.01])
    got = first_step_acceleration([{"kind": "joint_damping", "damping": b.tolist()}])
    pr = pin_robot(load_robot("serial_3r"))
    m = pin.crba(pr.model, pr.data, Q)
    m = np.triu(m) + np.triu(m, 1).T
    h = pin.nonLinearEffects(pr.model, pr.data, Q, DQ)
    dt = 1e-3
    # MuJoCo's Euler integrator takes joint damping implicitly: (M + dt B) a = -h - B dq
    want = np.linalg.solve(m + dt * np.diag(b), -h - b * DQ)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)


def test_a_payload_comes_off_at_its_end():
    sc = parse_scenario(yaml.safe_dump({**BASE, "disturbances": [
        {"kind": "payload", "mass": 1.0, "onset_s": 0.0, "end_s": 0.005}]}), robots=load_robot)
    arm = ArmPhysics(load_robot("serial_3r"), sc.physics_rate_hz, sc.disturbances)
    mass0 = float(arm.model.body_mass[arm._ee_body])
    arm.reset(Q, np.zeros(3))
    arm.step(np.zeros(3))
    assert arm.model.body_mass[arm._ee_body] == mass0 + 1.0
    for _ in range(6):
        arm.step(np.zeros(3))
    assert arm.model.body_mass[arm._ee_body] == mass0


@pytest.mark.parametrize("profile, strength", [
    ({"kind": "constant"}, lambda tau: 1.0),
    ({"kind": "ramp", "rise_s": 0.4}, lambda tau: min(1.0, tau / 0.4)),
    ({"kind": "sine", "period_s": 0.3, "phase_rad": 0.5}, lambda tau: np.sin(2 * np.pi * tau / 0.3 + 0.5)),
    ({"kind": "impulse", "width_s": 0.05}, lambda tau: 1.0 if tau < 0.05 else 0.0),
    ({"kind": "piecewise", "points": [[0.0, 0.0], [0.1, 2.0], [0.3, -1.0]]},
     lambda tau: float(np.interp(tau, [0.0, 0.1, 0.3], [0.0, 2.0, -1.0]))),
])
def test_a_profile_scales_a_disturbance_over_time(profile, strength):
    torque = np.array([1.5, -2.0, 0.7])
    force = np.array([3.0, 0.0, -4.0])
    sc = parse_scenario(yaml.safe_dump({**BASE, "disturbances": [
        {"kind": "joint_torque", "torque": torque.tolist(), "onset_s": 0.2, "profile": profile},
        {"kind": "ee_force", "force": force.tolist(), "onset_s": 0.2, "profile": profile}]}), robots=load_robot)
    robot = load_robot("serial_3r")
    pr = pin_robot(robot)
    for t in (0.1, 0.2, 0.23, 0.26, 0.41, 0.9):
        arm = ArmPhysics(robot, sc.physics_rate_hz, sc.disturbances)
        arm.reset(Q, DQ)
        arm.data.time = t
        v0 = arm.dq.copy()
        arm.step(np.zeros(3))
        s = strength(t - 0.2) if t >= 0.2 else 0.0
        load = s * (torque + force @ ee_jacobian(pr, Q))
        np.testing.assert_allclose((arm.dq - v0) / arm.dt, forward_dynamics(pr, Q, DQ, load), rtol=1e-6, atol=1e-6)


def test_on_off_faults_take_no_profile():
    with pytest.raises(ScenarioError, match="only the constant profile"):
        parse_scenario(yaml.safe_dump({**BASE, "disturbances": [
            {"kind": "dead_joint", "joints": [0], "profile": {"kind": "ramp", "rise_s": 1.0}}]}), robots=load_robot)


def coulomb_run(tmp_path, name: str, q0: list[float], friction: list[float], duration_s: float,
                dq0: list[float] | None = None):
    from harness.log.reader import read_log
    from harness.run.runner import run_scenario

    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump({**BASE, "name": name, "duration_s": duration_s, "initial": {"q": q0, "dq": dq0},
                                 "checks": {}, "allow_infeasible": True,
                                 "disturbances": [{"kind": "coulomb_friction", "torque": friction}]}))
    r = run_scenario(p, out=tmp_path / "runs")
    assert r.outcome == "finished", r.problems
    return read_log(r.log_path).states


def test_coulomb_friction_while_sliding_is_its_torque_against_the_motion(tmp_path):
    f = np.array([0.5, 0.3, 0.2])
    got = first_step_acceleration([{"kind": "coulomb_friction", "torque": f.tolist()}])
    pr = pin_robot(load_robot("serial_3r"))
    np.testing.assert_allclose(got, forward_dynamics(pr, Q, DQ, -f * np.sign(DQ)), rtol=1e-9, atol=1e-9)
    # in the log: the zero-torque arm falling through the friction, stepped again by semi-implicit Euler on
    # pinocchio's dynamics from each logged state, lands on the next one while no joint turns round
    s = coulomb_run(tmp_path, "slide", Q.tolist(), [0.05, 0.5, 0.2], 1.0, [1.0, -0.7, 1.1])
    checked = 0
    for k in range(len(s.seq) - 1):
        q, dq = s.q[k].copy(), s.dq[k].copy()
        if np.min(np.abs(dq)) < 0.05:
            continue
        sign = np.sign(dq)
        for _ in range(10):
            dq += 1e-3 * forward_dynamics(pr, q, dq, -np.array([0.05, 0.5, 0.2]) * sign)
            q += 1e-3 * dq
        if np.all(np.sign(dq) == sign):
            np.testing.assert_allclose(np.r_[q, dq], np.r_[s.q[k + 1], s.dq[k + 1]], atol=1e-9)
            checked += 1
    assert checked > 30


def test_coulomb_friction_holds_a_joint_at_rest_against_a_smaller_load(tmp_path):
    q0 = np.array([0.3, 0.8, -0.6])
    g = gravity(pin_robot(load_robot("serial_3r")), q0)  # the load at rest under zero torque
    s = coulomb_run(tmp_path, "stick", q0.tolist(), (np.abs(g) * 1.5 + 0.05).tolist(), 1.0)
    assert np.max(np.abs(s.q - q0)) < 2e-3  # a creep of ~1e-3 rad/s (docs/faults.md), where it would fall
    weak = coulomb_run(tmp_path, "fall", q0.tolist(), (np.abs(g) * 0.5).tolist(), 0.3)
    assert np.max(np.abs(weak.q - q0)) > 0.05
