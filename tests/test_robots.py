"""Robot descriptions: MuJoCo (the plant) and pinocchio (the controller) read one file the same way."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from fr3_bridge.emulator_process import EMU_PYTHON
from harness.model.dynamics import (
    ee_jacobian,
    ee_position,
    ee_position_jacobian,
    forward_dynamics,
    gravity,
    mass_matrix,
    nonlinear_effects,
    pin_robot,
)
from harness.model.robots import load_robot, mujoco_model, robot_names, serial
from harness.model.robots.build_fr3 import build as build_fr3
from harness.model.robots.build_fr3 import franka_sim_urdf

ALL = robot_names()
N_SAMPLES = 20


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / max(1.0, np.linalg.norm(b)))


def samples(robot, seed: int = 7):
    rng = np.random.default_rng(seed)
    for _ in range(N_SAMPLES):
        yield (
            rng.uniform(robot.q_min, robot.q_max),
            rng.uniform(-robot.dq_max, robot.dq_max),
            rng.uniform(-robot.tau_max, robot.tau_max),
        )


def test_names():
    assert ALL == ["serial_3r", "serial_4r", "serial_5r", "serial_6r", "serial_7r", "fr3"]


def test_unknown_robot_names_the_valid_ones():
    with pytest.raises(ValueError) as exc:
        load_robot("nope")
    msg = str(exc.value)
    assert "'nope'" in msg
    for name in ALL:
        assert name in msg


@pytest.mark.parametrize("name", ALL)
def test_mujoco_and_pinocchio_agree(name):
    robot = load_robot(name)
    pr = pin_robot(robot)
    m = mujoco_model(robot)
    d = mujoco.MjData(m)
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, robot.ee_frame)
    full_m = np.zeros((m.nv, m.nv))
    jacp = np.zeros((3, m.nv))
    for q, dq, tau in samples(robot):
        d.qpos[:], d.qvel[:], d.ctrl[:] = q, dq, tau
        mujoco.mj_forward(m, d)
        assert d.ncon == 0
        assert rel(d.qacc, forward_dynamics(pr, q, dq, tau)) <= 1e-6
        assert rel(d.qfrc_bias, nonlinear_effects(pr, q, dq)) <= 1e-6
        mujoco.mj_fullM(m, d, full_m)
        assert rel(full_m, mass_matrix(pr, q)) <= 1e-6
        assert rel(d.site_xpos[site], ee_position(pr, q)) <= 1e-6
        mujoco.mj_jacSite(m, d, jacp, None, site)
        assert rel(jacp, ee_jacobian(pr, q)) <= 1e-6
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        assert rel(d.qfrc_bias, gravity(pr, q)) <= 1e-6


@pytest.mark.parametrize("name", ALL)
def test_dynamics_helpers_are_consistent(name):
    robot = load_robot(name)
    pr = pin_robot(robot)
    for q, dq, tau in samples(robot, seed=3):
        mm = mass_matrix(pr, q)
        assert np.allclose(mm, mm.T, atol=0) and np.all(np.linalg.eigvalsh(mm) > 0)
        # ABA inverts M ddq + nle = tau
        ddq = forward_dynamics(pr, q, dq, tau)
        assert rel(mm @ ddq + nonlinear_effects(pr, q, dq), tau) <= 1e-9
        x, jac = ee_position_jacobian(pr, q)
        assert np.array_equal(x, ee_position(pr, q)) and np.allclose(jac, ee_jacobian(pr, q), atol=1e-14)
        # the Jacobian is the derivative of the position
        h = 1e-6
        fd = np.column_stack([(ee_position(pr, q + h * e) - ee_position(pr, q - h * e)) / (2 * h) for e in np.eye(robot.nq)])
        assert np.abs(fd - jac).max() < 1e-8


@pytest.mark.parametrize("name", ALL)
def test_plant_model_settings(name):
    robot = load_robot(name)
    m = mujoco_model(robot)
    assert m.opt.timestep == 0.001
    assert np.allclose(m.opt.gravity, [0, 0, -9.81])
    assert m.nq == m.nv == m.nu == robot.nq
    assert tuple(m.joint(i).name for i in range(m.njnt)) == robot.joint_names
    assert np.all(m.actuator_trnid[:, 0] == np.arange(robot.nq))
    assert np.all(m.actuator_gear[:, 0] == 1) and np.all(m.actuator_gear[:, 1:] == 0)
    assert not m.actuator_ctrllimited.any() and not m.actuator_forcelimited.any()
    assert not m.jnt_actfrclimited.any()
    assert not m.dof_damping.any() and not m.dof_frictionloss.any() and not m.dof_armature.any()
    assert not m.jnt_stiffness.any()
    assert not m.geom_contype.any() and not m.geom_conaffinity.any()
    # the file is the source of the limits the Robot reports
    assert np.array_equal(m.jnt_range[:, 0], robot.q_min) and np.array_equal(m.jnt_range[:, 1], robot.q_max)
    assert mujoco_model(robot) is not m  # a fresh model each call: callers may change options


@pytest.mark.parametrize("name", ALL)
def test_robot_record(name):
    robot = load_robot(name)
    assert load_robot(name) is robot
    n = robot.nq
    for a in (robot.q_min, robot.q_max, robot.dq_max, robot.tau_max, robot.q_home):
        assert a.shape == (n,) and not a.flags.writeable
    assert np.all(robot.q_min < robot.q_max) and np.all(robot.dq_max > 0) and np.all(robot.tau_max > 0)
    assert robot.model_path.is_file()
    assert pin_robot(robot).model.frames[pin_robot(robot).ee_frame_id].name == robot.ee_frame


@pytest.mark.parametrize("name", ALL)
def test_home_pose_is_comfortable(name):
    robot = load_robot(name)
    pr = pin_robot(robot)
    q = robot.q_home
    assert min((q - robot.q_min).min(), (robot.q_max - q).min()) > 0.3
    assert np.linalg.svd(ee_jacobian(pr, q), compute_uv=False).min() > 0.2  # m/rad: far from singular
    assert np.all(np.abs(gravity(pr, q)) < 0.5 * robot.tau_max)


# ---------------------------------------------------------------- the serial arms are the paper's


@pytest.mark.parametrize("n", list(serial.N_RANGE))
def test_serial_arm_parameters(n):
    robot = load_robot(f"serial_{n}r")
    m = mujoco_model(robot)
    l, mass = 0.33, 0.6
    axes = [(0, 0, 1), (0, 1, 0), (0, 1, 0), (0, 0, 1), (0, 1, 0), (0, 0, 1), (0, 1, 0)][:n]
    assert np.array_equal(m.jnt_axis, np.array(axes, float))
    assert np.allclose(m.body_mass[1:], mass)
    assert np.allclose(m.body_ipos[1:], [l / 2, 0, 0])
    assert np.allclose(m.body_inertia[1:, 1:], mass * l**2 / 12) and np.all(m.body_inertia[1:, 0] <= 1e-6)
    assert np.allclose(m.body_pos[1:], [[0, 0, 0]] + [[l, 0, 0]] * (n - 1))
    assert np.allclose(ee_position(pin_robot(robot), np.zeros(n)), [n * l, 0, 0])
    assert np.allclose(robot.q_min, -2.9) and np.allclose(robot.q_max, 2.9)
    assert np.allclose(robot.dq_max, 10) and np.allclose(robot.tau_max, 50) and robot.tau_rate_max is None
    assert robot.ee_frame == "ee"


def test_serial_3r_closed_forms():
    """The 3R against hand-derived kinematics and gravity (not against either library)."""
    pr = pin_robot(load_robot("serial_3r"))
    l, m, g = 0.33, 0.6, 9.81
    rng = np.random.default_rng(11)
    for q1, q2, q3 in rng.uniform(-2.9, 2.9, (20, 3)):
        # joints 2, 3 about y: a link at pitch a points along (cos a, 0, -sin a)
        r = l + l * np.cos(q2) + l * np.cos(q2 + q3)
        z = -l * np.sin(q2) - l * np.sin(q2 + q3)
        assert np.allclose(ee_position(pr, np.array([q1, q2, q3])), [r * np.cos(q1), r * np.sin(q1), z], atol=1e-12)
        # V = m g sum(z_com): dV/dq
        g2 = -m * g * (1.5 * l * np.cos(q2) + 0.5 * l * np.cos(q2 + q3))
        g3 = -m * g * 0.5 * l * np.cos(q2 + q3)
        assert np.allclose(gravity(pr, np.array([q1, q2, q3])), [0, g2, g3], atol=1e-12)
    # stretched out along x: joint 1 sees three rods at 0.165, 0.495, 0.825 m
    i_rod = m * l**2 / 12
    m11 = 3 * i_rod + m * l**2 * (0.5**2 + 1.5**2 + 2.5**2)
    assert np.isclose(mass_matrix(pr, np.zeros(3))[0, 0], m11, rtol=1e-12)


def test_serial_files_are_deterministic():
    assert serial.mjcf_text(5) == serial.mjcf_text(5)
    robot = load_robot("serial_5r")
    assert robot.model_path.read_text() == serial.mjcf_text(5)


# ---------------------------------------------------------------- the FR3 is the URDF's


@pytest.fixture(scope="module")
def urdf() -> Path:
    """The URDF franka-sim ships, found in the emulator's venv (make test builds it first)."""
    return franka_sim_urdf(EMU_PYTHON)


def _urdf_joints(urdf: Path):
    root = ET.parse(urdf).getroot()
    return [j for j in root.findall("joint") if j.get("type") == "revolute"]


def test_fr3_limits_equal_the_urdf(urdf):
    robot = load_robot("fr3")
    joints = _urdf_joints(urdf)
    assert robot.joint_names == tuple(j.get("name") for j in joints)
    lim = [j.find("limit").attrib for j in joints]
    assert np.array_equal(robot.q_min, [float(a["lower"]) for a in lim])
    assert np.array_equal(robot.q_max, [float(a["upper"]) for a in lim])
    assert np.array_equal(robot.dq_max, [float(a["velocity"]) for a in lim])
    assert np.array_equal(robot.tau_max, [float(a["effort"]) for a in lim])
    assert np.array_equal(robot.tau_max, [87, 87, 87, 87, 12, 12, 12])
    assert robot.tau_rate_max == 1000.0
    assert np.allclose(robot.q_home, [0, -np.pi / 4, 0, -3 * np.pi / 4, 0, np.pi / 2, np.pi / 4])
    assert robot.ee_frame == "flange"


def test_fr3_dynamics_equal_the_urdf(urdf):
    """Our MJCF against pinocchio's own URDF parser: catches any slip in the conversion."""
    robot = load_robot("fr3")
    ours = pin_robot(robot)
    model = pin.buildModelFromUrdf(str(urdf))  # meshes are only read by the geometry parser
    ref = type(ours)(model, model.createData(), model.getFrameId("link8"), robot)
    assert tuple(model.names)[1:] == robot.joint_names
    for q, dq, tau in samples(robot, seed=5):
        assert rel(ee_position(ours, q), ee_position(ref, q)) <= 1e-9
        assert rel(mass_matrix(ours, q), mass_matrix(ref, q)) <= 1e-9
        assert rel(nonlinear_effects(ours, q, dq), nonlinear_effects(ref, q, dq)) <= 1e-9
        assert rel(forward_dynamics(ours, q, dq, tau), forward_dynamics(ref, q, dq, tau)) <= 1e-8


def test_fr3_file_is_up_to_date(urdf):
    assert load_robot("fr3").model_path.read_text() == build_fr3(urdf), "rerun python -m harness.model.robots.build_fr3"
