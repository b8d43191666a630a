"""Scenarios no controller could meet are refused before any process starts (harness.model.feasibility)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import yaml

from harness.contract.scenario import parse_scenario
from harness.model.feasibility import needed_commands, shortfalls
from harness.model.reference import compute_reference
from harness.model.robots import load_robot, mujoco_model
from harness.run.runner import run_scenario

ROOT = Path(__file__).resolve().parent.parent
BASE = yaml.safe_load((ROOT / "scenarios/computed_torque.yaml").read_text())
THREE = [  # the paper's three disturbances at once, on the 3R arm
    {"kind": "actuator_fault", "gain": -0.6, "onset_s": 2},
    {"kind": "joint_torque", "torque": 10, "onset_s": 4},
    {"kind": "ee_force", "force": [20, 20, 20], "onset_s": 6},
]


def test_the_three_disturbance_scenario_exits_2_before_any_process_starts(tmp_path):
    sc = tmp_path / "three.yaml"
    sc.write_text(yaml.safe_dump({**BASE, "name": "three", "disturbances": THREE}))
    out = tmp_path / "runs"
    p = subprocess.run([sys.executable, "-m", "harness.cli.main", "run", str(sc), "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert "infeasible" in p.stderr and "joint joint1 needs" in p.stderr and "at t = 6.00 s" in p.stderr, p.stderr
    assert "tau_max 50 Nm x 0.4" in p.stderr
    assert not out.exists() or not any(out.iterdir())  # nothing made: no run folder, no log


def test_the_need_is_mujocos_inverse_dynamics_less_the_loads_over_the_actuator_gain():
    # an independent engine: MuJoCo's mj_inverse at the reference states, the loads applied by hand
    sc = parse_scenario(yaml.safe_dump({**BASE, "duration_s": 3.0, "disturbances": [
        {"kind": "actuator_fault", "gain": -0.3, "onset_s": 1.0},
        {"kind": "joint_torque", "torque": [2.0, -1.0, 0.5], "onset_s": 2.0},
        {"kind": "ee_force", "force": [0.0, 0.0, -5.0], "onset_s": 2.5}]}), robots=load_robot)
    robot = load_robot(sc.robot)
    ref = compute_reference(sc)
    needs = needed_commands(sc, robot, ref)
    u, gain, switching = needs.command, needs.gain, needs.switching
    m = mujoco_model(robot)
    d = mujoco.MjData(m)
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, robot.ee_frame)
    jac = np.zeros((3, m.nv))
    for k in range(0, len(ref.t), 7):
        t = ref.t[k]
        d.qpos[:], d.qvel[:], d.qacc[:] = ref.q[k], ref.dq[k], ref.ddq[k]
        mujoco.mj_inverse(m, d)
        load = np.zeros(3)
        if t >= 2.0:
            load += [2.0, -1.0, 0.5]
        if t >= 2.5:
            mujoco.mj_jacSite(m, d, jac, None, site)
            load += np.array([0.0, 0.0, -5.0]) @ jac
        g = 0.7 if t >= 1.0 else 1.0
        np.testing.assert_allclose(u[k], (d.qfrc_inverse - load) / g, rtol=1e-6, atol=1e-6)
        assert np.all(gain[k] == g)
    assert np.flatnonzero(switching).tolist() == [100, 200, 250]


def test_allow_infeasible_runs_it_with_a_warning(tmp_path):
    data = {**BASE, "name": "weak", "duration_s": 1.0, "allow_infeasible": True,
            "disturbances": [{"kind": "joint_torque", "torque": [60.0, 0.0, 0.0], "onset_s": 0.5}]}  # over 50 Nm
    sc = tmp_path / "weak.yaml"
    sc.write_text(yaml.safe_dump(data))
    said = []
    r = run_scenario(sc, out=tmp_path / "runs", say=said.append)
    assert r.outcome == "finished"
    assert any(s.startswith("warning: infeasible scenario") and "at t = 0.50 s" in s for s in said), said


def test_a_too_fast_reference_is_refused_on_the_torque_rate():
    sc = parse_scenario(yaml.safe_dump({**BASE, "robot": "fr3", "duration_s": 2.0,
                                        "path": {"kind": "joint_sine", "amp": 0.08, "freq_hz": 4.0}}),
                        robots=load_robot)
    found = shortfalls(sc, load_robot("fr3"), compute_reference(sc))  # within the velocity limits, not the rate
    assert found and {s.what for s in found} == {"torque rate"}
    assert all(s.limit == 1000.0 and s.need > 1000.0 for s in found)


def test_a_dead_motor_or_a_lowered_limit_is_named_as_the_reason():
    sc = parse_scenario(yaml.safe_dump({**BASE, "duration_s": 2.0, "disturbances": [
        {"kind": "dead_joint", "joints": [1], "onset_s": 1.0},
        {"kind": "torque_limit", "tau_max": [0.01, 50.0, 50.0], "onset_s": 0.5}]}), robots=load_robot)
    found = {s.joint: s for s in shortfalls(sc, load_robot("serial_3r"), compute_reference(sc))}
    assert "a dead motor" in found["joint2"].why and found["joint2"].limit == 0.0 and found["joint2"].t_s == 1.0
    assert "lowered by a fault" in found["joint1"].why and found["joint1"].limit == 0.01


def test_a_payload_and_joint_friction_add_what_mujoco_says_they_need():
    from plant_sim.physics import ArmPhysics

    payload = {"kind": "payload", "mass": 2.0, "com": [0.0, 0.0, 0.05], "onset_s": 1.0}
    sc = parse_scenario(yaml.safe_dump({**BASE, "duration_s": 2.0, "disturbances": [payload]}), robots=load_robot)
    robot = load_robot(sc.robot)
    ref = compute_reference(sc)
    needs = needed_commands(sc, robot, ref)
    arm = ArmPhysics(robot, sc.physics_rate_hz, sc.disturbances)  # MuJoCo, with the payload put on at 1 s
    for k in (50, 150, 190):
        arm.apply_arm_faults(ref.t[k])
        d = arm.data
        d.qpos[:], d.qvel[:], d.qacc[:] = ref.q[k], ref.dq[k], ref.ddq[k]
        mujoco.mj_inverse(arm.model, d)
        np.testing.assert_allclose(needs.torque[k], d.qfrc_inverse, rtol=1e-6, atol=1e-6)
    assert np.max(np.abs(needs.torque[150] - needed_commands(
        parse_scenario(yaml.safe_dump({**BASE, "duration_s": 2.0}), robots=load_robot), robot, ref).torque[150])) > 0.1
    damped = parse_scenario(yaml.safe_dump({**BASE, "duration_s": 2.0, "disturbances": [
        {"kind": "joint_damping", "damping": [1.0, 2.0, 3.0]}]}), robots=load_robot)
    plain = parse_scenario(yaml.safe_dump({**BASE, "duration_s": 2.0}), robots=load_robot)
    np.testing.assert_allclose(needed_commands(damped, robot, ref).torque - needed_commands(plain, robot, ref).torque,
                               ref.dq * [1.0, 2.0, 3.0], atol=1e-12)


def test_a_load_with_a_profile_is_needed_as_its_profile_says():
    sine = {"kind": "sine", "period_s": 0.5}
    sc = parse_scenario(yaml.safe_dump({**BASE, "duration_s": 2.0, "disturbances": [
        {"kind": "joint_torque", "torque": [4.0, -2.0, 1.0], "onset_s": 0.5, "profile": sine}]}), robots=load_robot)
    plain = parse_scenario(yaml.safe_dump({**BASE, "duration_s": 2.0}), robots=load_robot)
    robot = load_robot(sc.robot)
    ref = compute_reference(sc)
    diff = needed_commands(plain, robot, ref).command - needed_commands(sc, robot, ref).command
    s = np.where(ref.t >= 0.5 - 1e-9, np.sin(2 * np.pi * (ref.t - 0.5) / 0.5), 0.0)
    np.testing.assert_allclose(diff, s[:, None] * [4.0, -2.0, 1.0], atol=1e-9)


def test_a_condition_onset_is_needed_from_where_the_reference_meets_it():
    plain = parse_scenario(yaml.safe_dump({**BASE, "duration_s": 2.0}), robots=load_robot)
    robot = load_robot(plain.robot)
    ref = compute_reference(plain)
    v = 0.5 * np.abs(ref.dq[:, 1]).max()
    for above, start in ((v, ref.t[np.argmax((np.abs(ref.dq[:, 1]) > v) & (ref.t >= 0.2 - 1e-9))]),
                         (1e3, 0.2)):  # never met by the reference: counted from when it is watched
        sc = parse_scenario(yaml.safe_dump({**BASE, "duration_s": 2.0, "disturbances": [
            {"kind": "joint_torque", "torque": [4.0, -2.0, 1.0], "onset_s": 0.2, "duration_s": 0.5,
             "onset_when": {"kind": "joint_speed", "joint": 1, "above_rad_s": float(above)}}]}), robots=load_robot)
        diff = needed_commands(plain, robot, ref).command - needed_commands(sc, robot, ref).command
        on = (ref.t >= start - 1e-9) & (ref.t < start + 0.5 - 1e-9)
        assert 0.2 <= start < 1.5
        np.testing.assert_allclose(diff, on[:, None] * [4.0, -2.0, 1.0], atol=1e-9)


def test_dry_friction_and_ripple_are_needed_at_the_reference():
    plain = parse_scenario(yaml.safe_dump({**BASE, "duration_s": 2.0}), robots=load_robot)
    sc = parse_scenario(yaml.safe_dump({**BASE, "duration_s": 2.0, "disturbances": [
        {"kind": "coulomb_friction", "torque": [0.5, 1.0, 0.2]},
        {"kind": "torque_ripple", "amplitude": [0.3, 0.2, 0.1], "cycles_per_rev": 6, "phase_rad": 0.4}]}),
        robots=load_robot)
    robot = load_robot(sc.robot)
    ref = compute_reference(sc)
    diff = needed_commands(sc, robot, ref).command - needed_commands(plain, robot, ref).command
    want = [0.5, 1.0, 0.2] * np.sign(ref.dq) - [0.3, 0.2, 0.1] * np.sin(6 * ref.q + 0.4)
    np.testing.assert_allclose(diff, want, atol=1e-9)
