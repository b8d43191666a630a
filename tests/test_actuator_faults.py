"""Actuator faults in the log: what the plant applied is (1 + gain) clamp(u, limit) on live joints.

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
