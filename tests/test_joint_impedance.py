"""The joint impedance controller: a spring and a damper per joint plus gravity, nothing scaled by M(q)."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from conftest import ROOT
from controller.joint_impedance import JointImpedanceConfig, JointImpedanceController
from harness.contract.errors import ConfigError
from harness.model.dynamics import gravity, mass_matrix, pin_robot
from harness.model.robots import load_robot
from harness.run.runner import run_scenario


def test_the_torque_is_gravity_plus_the_spring_and_the_damper_whatever_the_inertia():
    robot = load_robot("serial_3r")
    heavy = load_robot({"file": "serial_3r", "dynamics": {"armature": [1.0, 1.0, 1.0]}})
    cfg = JointImpedanceConfig(stiffness=[100, 50, 20], damping=[10, 5, 2])
    q, dq = np.array([0.2, -0.4, 0.6]), np.array([0.1, -0.2, 0.3])
    q_ref, dq_ref = q + [0.01, 0.02, -0.03], np.zeros(3)
    want = gravity(pin_robot(robot), q) + np.array([100, 50, 20]) * (q_ref - q) - np.array([10, 5, 2]) * dq
    for arm in (robot, heavy):  # the armature changes M(q), not this torque
        ctl = JointImpedanceController.from_config(cfg, arm, dt=0.01, seed=0)
        assert np.allclose(ctl.step(q, dq, q_ref, dq_ref, np.zeros(3)), want)
    default = JointImpedanceController.from_config(JointImpedanceConfig(), robot, dt=0.01, seed=0)
    inertia = np.diag(mass_matrix(pin_robot(robot), np.asarray(robot.q_home)))
    assert np.allclose(default.k, np.minimum(30.0 ** 2 * inertia, 7.0 * np.asarray(robot.tau_max)))
    assert np.allclose(default.d, 1.4 * np.sqrt(default.k * inertia))  # damping ratio 0.7
    with pytest.raises(ConfigError, match="stiffness: 2 values, need 3"):
        JointImpedanceConfig(stiffness=[1.0, 2.0]).preflight(robot, 0.01)


def test_it_tracks_a_ramped_joint_sine_in_a_run(tmp_path):
    sc = yaml.safe_load((ROOT / "scenarios" / "computed_torque.yaml").read_text())
    sc.update(name="impedance", duration_s=2.0, checks={}, controller={"kind": "joint_impedance"},
              path={"kind": "joint_sine", "amp": 0.2, "freq_hz": 0.5, "ramp_s": 0.5})
    p = tmp_path / "impedance.yaml"
    p.write_text(yaml.safe_dump(sc))
    r = run_scenario(p, out=tmp_path / "runs")
    assert r.outcome == "finished" and r.verdict == "success", [c.line() for c in r.checks if not c.passed]
    assert r.metrics["joint_rmse_rad"] < 0.02
