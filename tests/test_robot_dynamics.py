"""A robot file's dynamics block: what a real arm's drives and load add to its description (rotor inertia,
damping, friction, a payload, a command delay), read the same way by the sim plant (MuJoCo) and pinocchio."""

from __future__ import annotations

import subprocess
import sys

import mujoco
import numpy as np
import pytest
import yaml

from conftest import ROOT
from harness.contract.errors import RobotError
from harness.evaluate.metrics import applied_commands
from harness.log.reader import read_log
from harness.model.dynamics import mass_matrix, nonlinear_effects, pin_robot
from harness.model.robots import load_robot, mujoco_model
from harness.run.runner import run_scenario

LAB = {"file": "serial_3r", "name": "serial_3r_lab",
       "dynamics": {"armature": [0.05, 0.04, 0.03], "damping": [0.8, 0.6, 0.4], "frictionloss": [0.3, 0.2, 0.1],
                    "payload": {"mass": 0.5, "com": [0.0, 0.0, 0.02]}, "delay_ms": 2.0}}
Q = np.array([0.3, -0.5, 0.7])


def test_mujoco_steps_every_field_and_pinocchio_has_the_armature_and_the_payload():
    plain, lab = load_robot("serial_3r"), load_robot(LAB)
    assert lab.name == "serial_3r_lab" and lab.command_delay_s == 0.002 and lab.model_path != plain.model_path
    m = mujoco_model(lab)
    d = LAB["dynamics"]
    assert np.allclose(m.dof_armature, d["armature"]) and np.allclose(m.dof_damping, d["damping"])
    assert np.allclose(m.dof_frictionloss, d["frictionloss"])
    assert m.body("hil_payload").mass[0] == pytest.approx(0.5)
    pp, pl = pin_robot(plain), pin_robot(lab)
    dm = mass_matrix(pl, Q) - mass_matrix(pp, Q)
    assert np.all(np.diag(dm) > np.asarray(d["armature"]) - 1e-12)  # the rotor inertia, and the payload's
    # the payload's weight, through the Jacobian of its point: g(q) of the lab arm less the plain arm's
    data = mujoco.MjData(m)
    data.qpos[:] = Q
    mujoco.mj_forward(m, data)
    jac = np.zeros((3, m.nv))
    mujoco.mj_jacBody(m, data, jac, None, m.body("hil_payload").id)
    dg = nonlinear_effects(pl, Q, np.zeros(3)) - nonlinear_effects(pp, Q, np.zeros(3))
    assert np.allclose(dg, jac.T @ np.array([0, 0, 0.5 * 9.81]), atol=1e-9)


def test_the_sim_plant_adds_the_arms_command_delay(tmp_path):
    sc = yaml.safe_load((ROOT / "scenarios" / "computed_torque.yaml").read_text())
    sc.update(name="lab", duration_s=0.5, robot=LAB, checks={})
    p = tmp_path / "lab.yaml"
    p.write_text(yaml.safe_dump(sc))
    r = run_scenario(p, out=tmp_path / "runs")
    assert r.outcome == "finished", r.problems
    lat = applied_commands(read_log(r.log_path)).latency_ns / 1e6
    assert len(lat) == 50 and np.allclose(lat, 2.0)  # lockstep: the delay alone, on every command


@pytest.mark.parametrize("change, field", [
    ({"armature": [0.1, 0.1]}, "dynamics.armature: 2 values, the arm has 3"),
    ({"damping": [0.1, -0.1, 0.1]}, "must be >= 0"),
    ({"delay_ms": float("nan")}, "delay_ms"),
    ({"payload": {"mass": 1.0, "com": [0, 0]}}, "com"),
])
def test_a_bad_dynamics_block_is_refused_naming_the_field(change, field):
    with pytest.raises(RobotError, match=field.replace("(", r"\(")):
        load_robot({"file": "serial_3r", "dynamics": change})


def test_a_built_in_arm_takes_only_a_name_and_dynamics(tmp_path):
    with pytest.raises(RobotError, match="only name and dynamics"):
        load_robot({"file": "fr3", "joints": ["fr3_joint1"]})
    f = tmp_path / "fr3_lab.yaml"
    f.write_text(yaml.safe_dump({"file": "fr3", "dynamics": {"armature": [0.3] * 7}}))
    out = subprocess.run([sys.executable, "-m", "harness.cli.main", "info", "--robot", str(f)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "armature      0.3 0.3 0.3 0.3 0.3 0.3 0.3 kg m^2" in out.stdout


def test_a_model_trained_on_the_arm_serves_its_calibrated_twin_and_no_other_arm():
    """A lab file over the arm is the same arm with its drives measured: the arm's Koopman model loads for it."""
    from controller.koopman.model import ModelFileError, load_model

    lab = load_robot(LAB)
    assert lab.name == "serial_3r_lab" and lab.arm == "serial_3r"
    assert load_model(ROOT / "models" / "3r_momentum.npz", robot=lab.arm, dt=0.01) is not None
    with pytest.raises(ModelFileError, match="trained for robot 'serial_3r'"):
        load_model(ROOT / "models" / "3r_momentum.npz", robot=load_robot("serial_4r").arm, dt=0.01)
