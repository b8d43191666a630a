"""Actuator faults in the log: what the plant applied is (1 + gain) clamp(u, limit) on live joints, plus the
cogging ripple at the joint angle, and nothing while a motor crosses its backlash.

The plant publishes, with each state, the torque its actuators produced over the period before it
(plant_sim.physics ``applied``); the tests recompute that from the logged commands and docs/faults.md's
definitions, and check the faults switch at their onsets.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from harness.log.reader import read_log
from harness.run.runner import run_scenario

ROOT = Path(__file__).resolve().parent.parent
BASE = yaml.safe_load((ROOT / "scenarios/computed_torque.yaml").read_text())


def test_per_joint_gain_lowered_limit_and_dead_joint(tmp_path):
    faults = [{"kind": "actuator_fault", "gain": [0.0, -0.5, 0.2], "onset_s": 0.5},
              {"kind": "torque_limit", "tau_max": [50.0, 50.0, 0.05], "onset_s": 1.0, "end_s": 1.6},
              {"kind": "dead_joint", "joints": [0], "onset_s": 1.5}]
    sc = tmp_path / "act.yaml"
    sc.write_text(yaml.safe_dump({**BASE, "name": "act", "duration_s": 2.0, "disturbances": faults, "checks": {},
                                  "allow_infeasible": True}))  # a dead joint: no controller could track
    r = run_scenario(sc, out=tmp_path / "runs")
    assert r.outcome == "finished", r.problems
    log = read_log(r.log_path)
    cmd = log.commands.effort[np.argsort(log.commands.state_seq)]
    n = min(len(log.states.seq) - 1, len(cmd))
    cmd = cmd[:n]
    t = log.states.stamp_ns[:n] / 1e9  # the period each command was in force
    gain = np.ones_like(cmd) + np.where(t[:, None] >= 0.5 - 1e-9, [0.0, -0.5, 0.2], 0.0)
    limit = np.where((t[:, None] >= 1.0 - 1e-9) & (t[:, None] < 1.6 - 1e-9), [50.0, 50.0, 0.05], 50.0)
    live = np.where((t[:, None] >= 1.5 - 1e-9) & (np.arange(3) == 0), 0.0, 1.0)
    want = np.clip(cmd, -limit, limit) * gain * live
    np.testing.assert_allclose(log.states.effort[1:n + 1], want, atol=1e-12)
    assert np.any(np.abs(cmd[100:160, 2]) > 0.05)  # the lowered limit did clamp something
    assert np.all(log.states.effort[151:, 0] == 0.0) and np.any(cmd[150:, 0] != 0.0)  # the dead motor


def test_torque_ripple_is_periodic_in_the_joint_angle(tmp_path):
    a, n, phase = np.array([0.3, 0.2, 0.1]), np.array([6, 12, 4]), np.array([0.0, 0.5, -1.0])
    faults = [{"kind": "torque_ripple", "amplitude": a.tolist(), "cycles_per_rev": n.tolist(),
               "phase_rad": phase.tolist(), "onset_s": 0.5}]
    sc = tmp_path / "ripple.yaml"
    sc.write_text(yaml.safe_dump({**BASE, "name": "ripple", "duration_s": 1.5, "disturbances": faults,
                                  "checks": {}}))
    r = run_scenario(sc, out=tmp_path / "runs")
    assert r.outcome == "finished", r.problems
    log = read_log(r.log_path)
    cmd = log.commands.effort[np.argsort(log.commands.state_seq)]
    n_ = min(len(log.states.seq) - 1, len(cmd))
    s = log.states
    # a state's effort is the torque of the physics step just before it, at that step's angle: MuJoCo's
    # Euler step moves q by dt times the new velocity, so that angle is q - dq dt of the logged state
    q_step = s.q[1:n_ + 1] - s.dq[1:n_ + 1] * 1e-3
    t_step = s.stamp_ns[1:n_ + 1] / 1e9 - 1e-3
    ripple = np.where(t_step[:, None] >= 0.5 - 1e-9, a * np.sin(n * q_step + phase), 0.0)
    np.testing.assert_allclose(s.effort[1:n_ + 1], np.clip(cmd[:n_], -50.0, 50.0) + ripple, atol=1e-9)
    assert np.ptp(ripple[60:, 1]) > 0.2  # the arm turned through a good part of a ripple period


def test_backlash_cuts_the_torque_while_the_motor_crosses_its_gap():
    from harness.contract.scenario import parse_scenario
    from harness.model.dynamics import gravity, pin_robot
    from harness.model.robots import load_robot
    from plant_sim.physics import ArmPhysics

    w, inertia, q0 = 0.02, 0.01, np.array([0.3, 0.8, -0.6])
    sc = parse_scenario(yaml.safe_dump({**BASE, "disturbances": [
        {"kind": "backlash", "width_rad": [w, 0.0, 0.0], "motor_inertia": inertia}]}), robots=load_robot)
    arm = ArmPhysics(load_robot("serial_3r"), 1000.0, sc.disturbances)
    arm.reset(q0, np.zeros(3))
    g = gravity(pin_robot(load_robot("serial_3r")), q0)  # joints 1, 2 held; joint 0 (vertical) feels no gravity
    got, speed = [], []
    for k in range(200):
        arm.step(np.array([1.0 if k < 100 else -1.0, g[1], g[2]]))
        got.append(arm.applied[0])
        speed.append(arm.dq[0])
    got, speed = np.array(got), np.array(speed)
    cut = np.flatnonzero(got == 0.0)
    # from tooth to tooth the rotor alone, from rest relative to the coasting link: w = (u / J) T^2 / 2
    assert cut[0] == 100 and np.all(np.diff(cut) == 1)
    assert abs(len(cut) - np.sqrt(2 * w * inertia / 1.0) / 1e-3) <= 1
    assert np.all(got[:100] == 1.0) and np.all(got[cut[-1] + 1:] == -1.0)
    assert np.ptp(speed[cut]) < 1e-5 < speed[cut[0]]  # the link coasts: nothing drives it


def test_backlash_in_a_closed_loop_run_opens_a_gap_at_each_torque_reversal(tmp_path):
    w, inertia = 0.02, 0.01
    sc = tmp_path / "play.yaml"
    sc.write_text(yaml.safe_dump({**BASE, "name": "play", "duration_s": 3.0, "checks": {}, "disturbances": [
        {"kind": "backlash", "width_rad": w, "motor_inertia": inertia}]}))
    r = run_scenario(sc, out=tmp_path / "runs")
    assert r.outcome == "finished", r.problems
    log = read_log(r.log_path)
    cmd = log.commands.effort[np.argsort(log.commands.state_seq)]
    n = min(len(log.states.seq) - 1, len(cmd))
    cmd, effort = cmd[:n], log.states.effort[1:n + 1]
    cut = effort == 0.0
    assert np.all(cut | (effort == np.clip(cmd, -50.0, 50.0)))  # the command passes whole, or nothing does
    reversals = 0
    for j in range(3):
        flips = np.flatnonzero(np.diff(np.sign(cmd[:, j])) != 0) + 1
        starts = np.flatnonzero(np.diff(np.r_[False, cut[:, j]].astype(int)) == 1)
        np.testing.assert_array_equal(starts, flips)  # a gap opens exactly where the command turns round
        for f in flips:
            # the period the teeth meet again: the logged commands (held over 10 physics steps) turning the
            # rotor alone through w, the link's own motion neglected (hence one period either way)
            gap = slip = 0.0
            steps = 0
            while abs(gap) < w:
                slip += cmd[f + steps // 10, j] / inertia * 1e-3
                gap += slip * 1e-3
                steps += 1
            meet = f + (steps - 1) // 10
            assert abs(f + np.argmax(~cut[f:, j]) - meet) <= 1
            reversals += 1
    assert reversals >= 3
