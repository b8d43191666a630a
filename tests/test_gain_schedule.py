"""The pose-scheduled input gain: the model's q rows at each pose, the MPC's operating points, the switch.

Models are built from the rigid-body model (controller.koopman.linearized), so what is checked is the
schedule, not a training run.
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from controller.koopman.linearized import linearized_model
from controller.koopman.model import ModelFileError, load_model, save_model
from controller.koopman.schedule import TOLERANCE, choose, gain_distance, operating_points
from controller.koopman_mpc import KoopmanMpcConfig, KoopmanMpcController
from harness.contract.paths import JointSine
from harness.model.dynamics import inverse_mass_matrix, mass_matrix, pin_robot
from harness.model.ik import joint_reference
from harness.model.robots import load_robot
from harness.run.runner import run_scenario

ROBOT = load_robot("serial_3r")
PR = pin_robot(ROBOT)
DT = 0.01


def test_a_scheduled_models_q_rows_are_the_momentum_kinematics_at_each_pose(tmp_path):
    constant = linearized_model(ROBOT, ROBOT.q_home, DT)
    scheduled = constant.with_gain("scheduled", why="test")
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = ROBOT.q_min + rng.random(3) * (ROBOT.q_max - ROBOT.q_min)
        dq, u = rng.normal(size=3), rng.normal(size=3) * 5
        x = np.r_[q, mass_matrix(PR, q) @ dq]
        z = scheduled.lift(x)
        m_inv = inverse_mass_matrix(PR, q)
        np.testing.assert_allclose(m_inv @ mass_matrix(PR, q), np.eye(3), atol=1e-10)
        after = scheduled.step(z, u, m_inv)
        np.testing.assert_allclose(after[:3], q + DT * dq, atol=1e-12)  # q+ = q + dt M(q)^-1 p
        np.testing.assert_allclose(after, scheduled.at_pose(m_inv) @ z + scheduled.B @ u, atol=1e-12)
        np.testing.assert_allclose(after[3:], constant.step(z, u)[3:], atol=1e-12)  # the passive rows as learned
        # the constant model moves q with the home pose's inverse inertia, wherever the arm is
        np.testing.assert_allclose(constant.step(z, u)[:3], q + DT * np.linalg.solve(
            mass_matrix(PR, ROBOT.q_home), x[3:]), atol=1e-12)
    with pytest.raises(ValueError, match="m_inv"):
        scheduled.step(z, u)
    save_model(scheduled, tmp_path / "s.npz")
    back = load_model(tmp_path / "s.npz")
    assert back.scheduled and back.meta["why"] == "test" and not load_model(_saved(constant, tmp_path)).scheduled
    with pytest.raises(ValueError, match="momentum state"):
        linearized_model(ROBOT, ROBOT.q_home, DT, "nlk").with_gain("scheduled")


def _saved(model, folder):
    path = folder / "c.npz"
    save_model(model, path)
    return path


def test_a_model_file_with_an_unknown_gain_is_refused_naming_the_file(tmp_path):
    model = linearized_model(ROBOT, ROBOT.q_home, DT)
    model.meta["gain"] = "learned-per-pose"
    save_model(model, tmp_path / "bad.npz")
    with pytest.raises(ModelFileError, match=r"bad\.npz: gain 'learned-per-pose'"):
        load_model(tmp_path / "bad.npz")


def test_operating_points_cover_every_pose_of_the_reference_within_the_tolerance():
    rng = np.random.default_rng(0)
    diagonals = np.exp(np.cumsum(rng.normal(0, 0.006, size=(400, 4)), axis=0))  # a path through slowly changing poses
    kept, tol = operating_points(diagonals)
    assert kept[0] == 0 and tol == TOLERANCE and 1 < len(kept) <= 12
    worst = max(np.min(gain_distance(d, diagonals[kept])) for d in diagonals)
    assert worst <= np.log1p(TOLERANCE) + 1e-12
    # a reference sweeping far more than a dozen points' worth: the tolerance widens, the count holds
    wide = np.exp(np.linspace(0, 6, 300))[:, None] * np.ones((1, 2))
    kept, tol = operating_points(wide)
    assert len(kept) <= 12 and tol > TOLERANCE
    assert max(np.min(gain_distance(d, wide[kept])) for d in wide) <= np.log1p(tol) + 1e-12
    with pytest.raises(ValueError, match="non-positive"):
        operating_points(np.array([[1.0, -1.0]]))


def test_the_point_in_use_is_kept_while_within_tolerance_and_the_nearest_taken_past_it():
    points = np.array([[1.0, 1.0], [1.3, 1.0], [2.0, 1.0]])
    assert choose(np.array([1.1, 1.0]), points, 0, TOLERANCE) == 0  # nearer to 1.3's point, but 0 still holds
    assert choose(np.array([1.2, 1.0]), points, 0, TOLERANCE) == 1  # 20 % off: the nearest
    assert choose(np.array([1.9, 1.0]), points, 0, TOLERANCE) == 2


def _joint_sine_reference():
    spec = JointSine(amp=[1.0, 0.9, 0.9], freq_hz=0.25, ramp_s=1.0)
    return spec, joint_reference(ROBOT, spec, np.arange(801) * DT)


def test_the_controller_builds_its_mpc_at_each_operating_point_and_switches_as_the_pose_moves():
    _, ref = _joint_sine_reference()
    model = linearized_model(ROBOT, ref.q[0], DT).with_gain("scheduled")
    c = KoopmanMpcController(KoopmanMpcConfig(model="-"), PR, ref, DT, model=model)
    assert len(c._plans) > 1
    seen = set()
    for k in range(0, 800, 10):
        q, dq = ref.q[k], ref.dq[k]
        u = c.step(q, dq, k=k)
        assert np.all(np.abs(u) <= ROBOT.tau_max + 1e-9) and c.info.solver_status == "solved"
        seen.add(c._point)
        # the plan uses the point whose inverse inertia is within the tolerance of the arm's here
        d = gain_distance(np.diag(inverse_mass_matrix(PR, q)), c._points[[c._point]])[0]
        assert d <= np.log1p(c._tolerance) + 1e-12
        np.testing.assert_allclose(c._A_x, model.C @ c._plans[c._point][0])
    assert len(seen) > 1


def test_on_a_path_through_changing_inertia_the_scheduled_gain_tracks_better_than_the_constant_one(tmp_path):
    spec, ref = _joint_sine_reference()
    # the constant gain of the pose where the base joint is lightest: up to 3.9x the arm's elsewhere on the path,
    # as the paper's constant gain was on the Kinova's base joint (its MPC under-drives there)
    diagonal = np.array([inverse_mass_matrix(PR, q)[0, 0] for q in ref.q])
    assert diagonal.max() / diagonal.min() > 3.5
    constant = linearized_model(ROBOT, ref.q[int(np.argmax(diagonal))], DT)
    rmse = {}
    for name, model in (("constant", constant), ("scheduled", constant.with_gain("scheduled"))):
        save_model(model, tmp_path / f"{name}.npz")
        sc = tmp_path / f"{name}.yaml"
        sc.write_text(yaml.safe_dump({
            "name": name, "robot": "serial_3r", "duration_s": 8.0,
            "controller": {"kind": "koopman_mpc", "model": f"{name}.npz"},
            "path": spec.model_dump(),
            "disturbances": [{"kind": "joint_torque", "torque": "20%", "onset_s": 4.0}],
        }))
        res = run_scenario(sc, out=tmp_path / "runs")
        assert res.outcome == "finished" and not res.problems, res.problems
        rmse[name] = res.metrics["joint_rmse_rad"]
    assert rmse["scheduled"] < 0.7 * rmse["constant"], rmse
