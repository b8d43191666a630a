"""Reference paths and IK: on the path, inside the limits, smooth, and loud when impossible."""

from __future__ import annotations

import time

import numpy as np
import pytest
from pydantic import ValidationError

from harness.contract.errors import PathError
from harness.contract.paths import Helix, Hold, Hypotrochoid, JointSine, parse_path
from harness.model.dynamics import ee_jacobian, ee_position, ee_velocity_acceleration, pin_robot
from harness.model.ik import arm_reach, default_centre, ee_path, joint_reference
from harness.model.robots import load_robot

DT = 0.01
T = np.arange(0, 10.0 + DT / 2, DT)  # 1001 samples: a 10 s run at 100 Hz
FIGURES = ["hypotrochoid", "petal", "tricuspid", "helix"]
PLANES = ["xy", "xz", "yz"]


@pytest.fixture(scope="module", params=["serial_3r", "fr3"])
def robot(request):
    return load_robot(request.param)


@pytest.mark.parametrize("plane", PLANES)
@pytest.mark.parametrize("kind", FIGURES)
def test_figure_is_tracked_smoothly(robot, kind, plane):
    spec = parse_path({"kind": kind, "plane": plane})
    ref = joint_reference(robot, spec, T)
    pr = pin_robot(robot)
    n = robot.nq
    assert ref.t is not None and np.array_equal(ref.t, T)
    assert ref.q.shape == ref.dq.shape == ref.ddq.shape == (T.size, n) and ref.ee.shape == (T.size, 3)
    pos, vel, acc = ee_path(spec, T, robot)
    assert np.array_equal(ref.ee, pos)

    # on the path at every sample
    fk = np.array([ee_position(pr, q) for q in ref.q])
    assert np.abs(fk - ref.ee).max() < 1e-4
    # inside the limits, with no jumps: each step is what the (bounded) speed allows
    assert np.all(ref.q >= robot.q_min) and np.all(ref.q <= robot.q_max)
    assert np.all(np.abs(ref.dq) <= robot.dq_max)
    steps = np.abs(np.diff(ref.q, axis=0))
    assert steps.max() <= 1.1 * np.abs(ref.dq).max() * DT
    # continuous from the start pose: the first sample is reached without a branch flip
    assert np.abs(ref.q[0] - robot.q_home).max() < 0.5

    # dq and ddq are the derivatives of q: the EE velocity/acceleration they imply match the path's
    scale_v, scale_a = np.abs(vel).max(), np.abs(acc).max()
    for k in range(0, T.size, 25):
        v = ee_jacobian(pr, ref.q[k]) @ ref.dq[k]
        assert np.abs(v - vel[k]).max() < 2e-3 * scale_v
        _, a = ee_velocity_acceleration(pr, ref.q[k], ref.dq[k], ref.ddq[k])
        assert np.abs(a - acc[k]).max() < 5e-3 * scale_a
    # ...and against finite differences of q itself
    assert np.abs(np.gradient(ref.q, T, axis=0)[1:-1] - ref.dq[1:-1]).max() < 1e-3 * np.abs(ref.dq).max()
    # ddq is not noisy: its own second difference is tiny next to its size
    jitter = np.abs(np.diff(ref.ddq, 2, axis=0)).max()
    assert jitter < 1e-2 * np.abs(ref.ddq).max()


@pytest.mark.parametrize("name", ["serial_4r", "serial_5r", "serial_6r", "serial_7r"])
def test_bigger_serial_arms_track_the_default_figures(name):
    robot = load_robot(name)
    pr = pin_robot(robot)
    for kind, plane in (("hypotrochoid", "xy"), ("tricuspid", "yz")):
        ref = joint_reference(robot, parse_path({"kind": kind, "plane": plane}), T[::2])
        fk = np.array([ee_position(pr, q) for q in ref.q])
        assert np.abs(fk - ref.ee).max() < 1e-4
        assert np.all(ref.q > robot.q_min + 0.3) and np.all(ref.q < robot.q_max - 0.3)


def test_default_centres_are_the_home_end_effector():
    r3, fr3 = load_robot("serial_3r"), load_robot("fr3")
    assert np.allclose(default_centre(r3), [0.7219, 0, 0.1212], atol=1e-4)
    assert np.allclose(default_centre(fr3), [0.3069, 0, 0.5903], atol=1e-4)
    _, reach = arm_reach(pin_robot(r3))
    assert np.isclose(reach, 0.99)


def test_explicit_centre_and_figure_closed_form():
    robot = load_robot("serial_3r")
    c, period = 0.04, 8.0
    spec = Hypotrochoid(c=c, period_s=period, centre=(0.6, 0.1, 0.3), plane="xz")
    pos, vel, acc = ee_path(spec, T)
    w = 2 * np.pi / period
    assert np.allclose(pos[:, 0], 0.6 + 2 * c * np.sin(w * T) - c * np.sin(4 * w * T))
    assert np.allclose(pos[:, 2], 0.3 + 2 * c * np.cos(w * T) - c * np.cos(4 * w * T))
    assert np.allclose(pos[:, 1], 0.1)
    # the analytic derivatives are the derivatives
    assert np.allclose(np.gradient(pos, T, axis=0)[1:-1], vel[1:-1], atol=1e-3)
    assert np.allclose(np.gradient(vel, T, axis=0)[1:-1], acc[1:-1], atol=1e-3)
    ref = joint_reference(robot, spec, T)
    assert np.abs(np.array([ee_position(pin_robot(robot), q) for q in ref.q]) - pos).max() < 1e-4


def test_helix_rises_by_its_pitch():
    spec = Helix(c=0.05, period_s=5.0, pitch=0.04, centre=(0.6, 0.0, 0.2))
    pos, _, _ = ee_path(spec, T)
    assert np.isclose(pos[-1, 2] - pos[0, 2], 0.04 * 10.0 / 5.0)
    assert np.allclose(np.hypot(pos[:, 0] - 0.6, pos[:, 1]), 0.05)


def test_start_branch_follows_the_start_pose():
    robot = load_robot("serial_3r")
    spec = parse_path({"kind": "petal"})
    up = joint_reference(robot, spec, T)
    # the same end effector with the elbow mirrored
    q2, q3 = robot.q_home[1], robot.q_home[2]
    down = joint_reference(robot, spec, T, q_start=np.array([0.0, q2 + q3, -q3]))
    assert np.all(up.q[:, 2] > 0) and np.all(down.q[:, 2] < 0)
    assert np.allclose(up.ee, down.ee)


def test_non_uniform_grid():
    robot = load_robot("fr3")
    t = np.sort(np.random.default_rng(2).uniform(0, 4, 300))
    ref = joint_reference(robot, parse_path({"kind": "petal", "plane": "yz"}), t)
    pr = pin_robot(robot)
    _, vel, _ = ee_path(parse_path({"kind": "petal", "plane": "yz"}), t, robot)
    v = np.array([ee_jacobian(pr, q) @ dq for q, dq in zip(ref.q, ref.dq)])
    assert np.abs(v - vel).max() < 1e-2 * np.abs(vel).max()


# ---------------------------------------------------------------- impossible paths


def test_centre_beyond_reach_names_point_and_reach():
    robot = load_robot("serial_3r")
    with pytest.raises(PathError) as exc:
        joint_reference(robot, Hypotrochoid(centre=(1.5, 0.0, 0.0)), T)
    msg = str(exc.value)
    assert "hypotrochoid" in msg and "serial_3r" in msg and "reach of 0.990 m" in msg and "t = 0.000 s" in msg
    assert isinstance(exc.value, ValueError)


def test_unreachable_start_inside_the_reach_sphere_reports_residual():
    # above the base: within 0.99 m of the origin, but the 3R's shoulder circles at 0.33 m
    robot = load_robot("serial_3r")
    with pytest.raises(PathError) as exc:
        joint_reference(robot, Hypotrochoid(c=0.02, centre=(0.0, 0.0, 0.9)), T)
    msg = str(exc.value)
    assert "start point" in msg and "IK residual" in msg and "mm" in msg and "reach 0.990 m" in msg


def test_later_unreachable_point_reports_time():
    # starts reachable, the helix climbs out of the 3R's workspace (not out of the reach sphere)
    robot = load_robot("serial_3r")
    with pytest.raises(PathError) as exc:
        joint_reference(robot, Helix(c=0.05, period_s=5.0, pitch=0.15, centre=(0.33, 0.0, 0.45)), T)
    msg = str(exc.value)
    assert "cannot track" in msg and "IK residual" in msg
    t_fail = float(msg.split("t = ")[1].split(" s")[0])
    assert 0.5 < t_fail < 10.0


def test_too_fast_is_refused():
    robot = load_robot("fr3")
    with pytest.raises(PathError, match="rad/s"):
        joint_reference(robot, Hypotrochoid(period_s=0.5), T[:200])


# ---------------------------------------------------------------- joint-space kinds


def test_hold(robot):
    q0 = robot.q_home + 0.05
    ref = joint_reference(robot, Hold(), T, q_start=q0)
    assert np.all(ref.q == q0) and not ref.dq.any() and not ref.ddq.any()
    assert np.allclose(ref.ee, ee_position(pin_robot(robot), q0))
    assert np.all(joint_reference(robot, Hold(), T).q == robot.q_home)


def test_joint_sine(robot):
    n = robot.nq
    amp = np.linspace(0.05, 0.3, n)
    spec = JointSine(amp=amp.tolist(), freq_hz=0.5)
    ref = joint_reference(robot, spec, T)
    w = 2 * np.pi * 0.5
    assert np.allclose(ref.q, robot.q_home + amp * np.sin(w * T)[:, None])
    assert np.allclose(ref.dq, amp * w * np.cos(w * T)[:, None])
    assert np.allclose(ref.ddq, -amp * w * w * np.sin(w * T)[:, None])
    assert np.allclose(np.gradient(ref.q, T, axis=0)[1:-1], ref.dq[1:-1], atol=1e-3)
    pr = pin_robot(robot)
    assert np.allclose(ref.ee[123], ee_position(pr, ref.q[123]))
    # one amplitude for all joints, per-joint frequencies
    ref = joint_reference(robot, JointSine(amp=0.1, freq_hz=[0.1 * (i + 1) for i in range(n)]), T)
    assert np.allclose(ref.q[:, -1], robot.q_home[-1] + 0.1 * np.sin(2 * np.pi * 0.1 * n * T))


def test_joint_sine_refuses_limits_and_bad_lengths(robot):
    with pytest.raises(PathError, match="outside its limits"):
        joint_reference(robot, JointSine(amp=3.0), T)
    with pytest.raises(PathError, match="joints"):
        joint_reference(robot, JointSine(amp=[0.1] * (robot.nq + 1)), T)
    with pytest.raises(PathError, match="rad/s"):
        joint_reference(robot, JointSine(amp=0.2, freq_hz=20.0), T)


# ---------------------------------------------------------------- the schema


def test_schema_validation():
    assert isinstance(parse_path({"kind": "helix", "c": 0.1}), Helix)
    spec = parse_path({"kind": "tricuspid", "centre": [0.5, 0, 0.4], "plane": "yz", "period_s": 12})
    assert spec.centre == (0.5, 0.0, 0.4) and spec.c == 0.05
    for bad in (
        {"kind": "petal", "c": 0},
        {"kind": "petal", "c": -0.1},
        {"kind": "petal", "period_s": 0},
        {"kind": "petal", "radius": 0.1},  # extra fields are typos
        {"kind": "petal", "plane": "xw"},
        {"kind": "petal", "centre": [0.5, 0.0]},
        {"kind": "petal", "c": float("nan")},
        {"kind": "spiral"},
        {"c": 0.05},
        {"kind": "joint_sine", "amp": -0.1},
        {"kind": "joint_sine", "freq_hz": [0.1, 0.0]},
        {"kind": "hold", "c": 0.05},
    ):
        with pytest.raises(ValidationError):
            parse_path(bad)


def test_bad_time_grid():
    robot = load_robot("serial_3r")
    with pytest.raises(ValueError, match="increasing"):
        joint_reference(robot, Hold(), np.array([0.0, 0.0, 0.1]))
    with pytest.raises(ValueError, match="q_start"):
        joint_reference(robot, Hold(), T, q_start=np.zeros(7))


@pytest.mark.parametrize("name", ["serial_3r", "fr3", "serial_7r"])
def test_ik_is_fast(name):
    robot = load_robot(name)
    joint_reference(robot, Hold(), T[:2])  # warm the model cache
    t0 = time.perf_counter()
    joint_reference(robot, parse_path({"kind": "hypotrochoid"}), T)
    assert time.perf_counter() - t0 < 2.0


def test_a_scenarios_path_is_solved_once_per_process_and_each_caller_gets_its_own_copy(monkeypatch, tmp_path):
    """A suite's long-lived worker runs each path under several disturbances and controllers: the IK runs
    once per (robot, path, time grid, start pose); a caller changing its reference changes nobody else's."""
    from pathlib import Path

    from harness.contract.scenario import load_scenario
    from harness.model import reference

    solved = []
    real = reference.joint_reference
    monkeypatch.setattr(reference, "joint_reference", lambda *a: solved.append(a[1].kind) or real(*a))
    monkeypatch.setattr(reference, "_solved", type(reference._solved)())
    root = Path(__file__).resolve().parent.parent
    sc = load_scenario(root / "scenarios/default.yaml", robots=load_robot)
    first = reference.compute_reference(sc)
    again = reference.compute_reference(sc.model_copy(update={"seed": 7, "controller": sc.controller}))
    assert solved == ["hypotrochoid"]
    for f in ("t", "q", "dq", "ddq", "ee"):
        assert np.array_equal(getattr(first, f), getattr(again, f))
    expected = again.q.copy()
    first.q[:] = 0.0
    assert np.array_equal(reference.compute_reference(sc).q, expected)
    # another time grid, another start pose: solved anew, and right
    longer = sc.model_copy(update={"duration_s": 12.0})
    assert len(reference.compute_reference(longer).t) == longer.n_steps + 1
    assert solved == ["hypotrochoid"] * 2
    assert np.array_equal(reference.compute_reference(longer).q[: len(expected)], expected)
    assert solved == ["hypotrochoid"] * 2


def test_a_ramped_joint_sine_starts_at_rest_and_its_closed_forms_are_its_derivatives():
    from harness.contract.paths import JointSine
    from harness.model.ik import _joint_sine
    from harness.model.robots import load_robot

    robot = load_robot("serial_3r")
    t = np.arange(0.0, 3.0, 1e-4)
    q, dq, ddq = _joint_sine(robot, JointSine(amp=[0.3, 0.2, 0.1], freq_hz=[0.7, 0.9, 1.1], ramp_s=1.0), t,
                             np.asarray(robot.q_home))
    assert np.allclose(q[0], robot.q_home) and not dq[0].any() and not ddq[0].any()
    assert np.abs(np.gradient(q, t, axis=0) - dq)[2:-2].max() < 1e-6
    assert np.abs(np.gradient(dq, t, axis=0) - ddq)[2:-2].max() < 1e-2  # no jump in ddq where the ramp ends
    full, *_ = _joint_sine(robot, JointSine(amp=[0.3, 0.2, 0.1], freq_hz=[0.7, 0.9, 1.1]), t, np.asarray(robot.q_home))
    assert np.allclose(q[t >= 1.0], full[t >= 1.0])  # past the ramp: the sine at full amplitude


def test_a_figure_sized_as_a_share_of_the_reach_is_that_share_of_arm_reach(robot):
    t = np.linspace(0.0, 10.0, 201)
    reach = arm_reach(pin_robot(robot))[1]
    shared = ee_path(Hypotrochoid(c="4%", period_s=10.0), t, robot)
    metres = ee_path(Hypotrochoid(c=0.04 * reach, period_s=10.0), t, robot)
    for a, b in zip(shared, metres):
        np.testing.assert_allclose(a, b, atol=1e-12)
    with pytest.raises(ValueError, match="pass the robot"):
        ee_path(Hypotrochoid(c="4%", centre=(0.5, 0.0, 0.2)), t)
