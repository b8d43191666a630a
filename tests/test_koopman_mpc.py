"""Koopman-MPC-GESO: the observer, the QP's bounds, the fallback, and closed-loop runs over the real wire.

Models here are built deterministically from the rigid-body model (controller.koopman.linearized),
so the tests check the controller and not a training run.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.koopman.linearized import linearized_model
from controller.koopman.model import load_model, save_model
from controller.koopman_mpc import KoopmanMpcConfig, KoopmanMpcController
from harness.contract import vocabulary as vocab
from harness.contract.paths import Hypotrochoid
from harness.log.reader import read_log
from harness.model.dynamics import pin_robot
from harness.model.ik import joint_reference
from harness.model.robots import load_robot
from harness.run.runner import run_scenario

ROOT = Path(__file__).resolve().parent.parent
ROBOT = load_robot("serial_3r")
DT = 0.01
T = np.arange(301) * DT
REF = joint_reference(ROBOT, Hypotrochoid(c=0.05, period_s=10.0, centre=(0.55, 0.0, 0.25)), T)


def controller(**opts) -> KoopmanMpcController:
    model = linearized_model(ROBOT, REF.q[0], DT, opts.pop("kind", "momentum"))
    return KoopmanMpcController(KoopmanMpcConfig(model="-", **opts), pin_robot(ROBOT), REF, DT, model=model)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=3, max_size=3), st.lists(st.floats(-20, 20), min_size=3, max_size=3),
       st.integers(0, 250), st.floats(-3, 3))
def test_commands_stay_within_torque_limits_for_any_state_and_reference(qf, dq, k, ref_offset):
    c = controller()
    c._pad = c._pad + ref_offset  # references anywhere, reachable or not
    q = ROBOT.q_min + (np.array(qf) + 1) / 2 * (ROBOT.q_max - ROBOT.q_min)
    u = c.step(q, np.array(dq), None, None, None, k=k)
    assert u.shape == (3,) and np.all(np.isfinite(u))
    assert np.all(np.abs(u) <= ROBOT.tau_max + 1e-9)
    if c.info.solver_status == "solved":
        # the plan keeps the predicted joint positions inside the limits, up to the soft-limit slack it pays for
        x = c.mpc.last_solution
        v, slack = x[: c.mpc.nv], x[c.mpc.nv:]
        free_q = c.mpc.free_response(c.model.lift(c.state(q, np.array(dq))), c._e)[c.mpc._qrows]
        qpred = free_q + c.mpc.Gamma_q @ v
        nb = len(qpred) // 3
        assert np.all(slack >= -1e-6)
        assert np.all(qpred >= np.tile(ROBOT.q_min, nb) - slack - 1e-4)
        assert np.all(qpred <= np.tile(ROBOT.q_max, nb) + slack + 1e-4)
        if ref_offset == 0 and np.all(np.abs(np.array(qf)) < 0.5) and np.all(np.abs(np.array(dq)) < 1):
            assert slack.max() < 1e-4  # well inside the limits the bounds are not bent


def test_solver_failure_falls_back_to_the_shifted_plan_and_says_so():
    c = controller()
    u0 = c.step(REF.q[0], REF.dq[0], None, None, None, k=0)
    plan = c.mpc_last.plan.copy()
    c.mpc.unconstrained_first = False  # PIQP must answer, even where the unconstrained minimiser would do
    c.mpc.solver.settings.max_iter = 1  # PIQP cannot converge in one iteration: a forced failure
    u1 = c.step(REF.q[1] + 0.05, REF.dq[1], None, None, None, k=1)
    assert c.info.solver_status != "solved"
    assert np.allclose(u1, np.clip(plan[1], -ROBOT.tau_max, ROBOT.tau_max))
    assert c.events and c.events[-1][0] == "solver_fallback"
    # non-finite data never reaches the solver and never leaves as a command
    u2 = c.step(np.array([np.nan, 0, 0]), REF.dq[2], None, None, None, k=2)
    assert np.all(np.isfinite(u2)) and np.all(np.abs(u2) <= ROBOT.tau_max)
    assert c.info.solver_status == "non-finite data"
    assert np.all(np.isfinite(c.geso.x_hat)) and np.all(np.isfinite(c.geso.d_hat))  # memory not poisoned
    assert np.all(np.isfinite(c.step(REF.q[3], REF.dq[3], None, None, None, k=3)))
    assert np.all(np.isfinite(u0))


@pytest.mark.parametrize("offset, saturates", [(0.0, False), (0.3, True)])
def test_the_unconstrained_answer_is_the_qps_optimum_and_piqp_takes_over_at_a_bound(offset, saturates):
    # on the reference the unconstrained minimiser keeps every bound and answers alone; 0.3 rad off it the
    # plan wants more torque than the arm has and PIQP solves the bounded QP. Either way the torque is the one
    # PIQP finds for the same QP, to its tolerance
    fast, full = controller(), controller()
    full.mpc.unconstrained_first = False
    for k in range(5):
        q = REF.q[k] + offset
        u = fast.step(q, REF.dq[k], None, None, None, k=k)
        u_piqp = full.step(q, REF.dq[k], None, None, None, k=k)
        assert fast.mpc_last.piqp is saturates and full.mpc_last.piqp
        assert np.max(np.abs(u - u_piqp)) < 1e-3 * max(1.0, np.max(np.abs(u_piqp)))
    if saturates:
        assert np.any(np.isclose(np.abs(fast.mpc_last.plan), ROBOT.tau_max, atol=1e-3))  # a bound is active


def _scenario(tmp_path: Path, name: str, kind: str, observer: bool, disturbances, path=None, duration=3.0) -> Path:
    q0 = REF.q[0]
    model = tmp_path / f"{kind}.npz"
    save_model(linearized_model(ROBOT, q0, DT, kind), model)
    data = {
        "name": name, "robot": "serial_3r", "duration_s": duration, "control_rate_hz": 100,
        # the paper's cost (one torque weight, no rate term): what these tests measure against the paper
        "controller": {"kind": "koopman_mpc", "model": model.name, "observer": observer, "r_weight": 1e-4,
                       "du_weight": 0.0},
        "path": path or {"kind": "hypotrochoid", "c": 0.05, "period_s": 10, "centre": [0.55, 0.0, 0.25]},
        "disturbances": disturbances,
    }
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_observer_estimate_converges_to_a_constant_injected_torque(tmp_path):
    # holding still at the pose the model is linearised at, the model is exact: d_hat's momentum rows
    # are then the injected torque itself
    sc = _scenario(tmp_path, "geso", "momentum", True, [{"kind": "joint_torque", "torque": [10, -5, 3], "onset_s": 0.5}],
                   path={"kind": "hold"}, duration=2.5)
    data = yaml.safe_load(sc.read_text())
    data["initial"] = {"q": REF.q[0].tolist()}
    sc.write_text(yaml.safe_dump(data))
    r = run_scenario(sc, out=tmp_path / "runs")
    log = read_log(r.log_path)
    assert r.outcome == vocab.FINISHED
    t = (log.estimates.stamp_ns - log.estimates.stamp_ns[0]) / 1e9
    d = log.estimates.disturbance[:, 3:]  # momentum rows: torque, Nm
    before = d[(t > 0.2) & (t < 0.5)].mean(axis=0)
    after = d[t > 1.5].mean(axis=0)
    np.testing.assert_allclose(after - before, [10, -5, 3], atol=0.2)
    assert np.abs(before).max() < 0.2


def test_momentum_with_observer_beats_nlk_under_a_constant_torque(tmp_path):
    d2 = [{"kind": "joint_torque", "torque": [10, 10, 10], "onset_s": 0.5}]
    mom = run_scenario(_scenario(tmp_path, "mom", "momentum", True, d2), out=tmp_path / "runs")
    nlk = run_scenario(_scenario(tmp_path, "nlk", "nlk", False, d2), out=tmp_path / "runs")
    assert mom.outcome == nlk.outcome == vocab.FINISHED
    assert mom.metrics["ee_rmse_m"] < 0.005
    assert mom.metrics["ee_rmse_m"] < nlk.metrics["ee_rmse_m"] / 3
    # and the log carries the controller's internals for every step
    log = read_log(mom.log_path)
    assert len(log.estimates.seq) == len(log.states.seq)
    assert set(log.estimates.solver_status) == {"solved"}


def test_bad_model_file_is_refused_before_the_run(tmp_path):
    from harness.contract.errors import ScenarioError
    from harness.contract.scenario import load_scenario

    sc = _scenario(tmp_path, "bad", "momentum", True, [])
    data = yaml.safe_load(sc.read_text())
    data["controller"]["model"] = "missing.npz"
    sc.write_text(yaml.safe_dump(data))
    with pytest.raises(ScenarioError, match="controller.model"):
        load_scenario(sc)


def test_audit_recomputes_with_the_attached_model_and_catches_a_swapped_one(tmp_path):
    from controller.process import recompute_commands
    from harness.evaluate.audit import audit_log
    from harness.log.seal import copy_log

    r = run_scenario(_scenario(tmp_path, "aud", "momentum", True, [], duration=1.0), out=tmp_path / "runs")
    rep = audit_log(r.log_path, recompute=recompute_commands)
    assert rep.passed, rep
    lines = str(rep)
    assert "attachment model.npz" in lines and "match bit for bit" in lines
    # another model's bytes in place of the run's: the hash says so, and the recompute disagrees
    other = tmp_path / "other.npz"
    save_model(linearized_model(ROBOT, REF.q[50], DT, "momentum"), other)
    swapped = tmp_path / "swapped.mcap"
    copy_log(r.log_path, swapped, replace_attachments={"model.npz": other.read_bytes()})
    bad = audit_log(swapped, recompute=recompute_commands)
    assert not bad.passed
    failed = [line for line in str(bad).splitlines() if line.strip().startswith("FAIL")]
    assert any("attachment model.npz" in line for line in failed)
    assert any("commands" in line and "differ" in line for line in failed)


def test_a_torque_reference_removes_the_offset_that_r_u_squared_leaves():
    # a unit mass on a line under a constant 5 N pull back (a "gravity" the input must hold), at rest on its
    # reference: with r |u|^2 the cheapest plan gives up position to spend less force; with the force the
    # reference needs as u_ref, holding still is free and the plan holds exactly 5 N
    from controller.blocks.mpc import LinearMpc

    dt = 0.01
    A = np.array([[1.0, dt, 0.0], [0.0, 1.0, -5.0 * dt], [0.0, 0.0, 1.0]])  # z = [x, v, 1]: the pull is in A
    B = np.array([[0.0], [dt], [0.0]])
    C = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    mpc = LinearMpc(A, B, C, horizon=20, q_weight=np.array([1e4, 1.0]), r_weight=np.array([0.01]),
                    u_min=np.array([-50.0]), u_max=np.array([50.0]))
    e, x_ref = np.zeros(3), np.zeros((20, 2))

    def settle(u_ref):
        z = np.array([0.0, 0.0, 1.0])
        for _ in range(300):
            z = A @ z + B @ mpc.solve(z, e, x_ref, u_ref=u_ref).plan[0]
        return z

    plain = settle(None)
    held = settle(np.full((20, 1), 5.0))
    assert abs(plain[0]) > 5e-5  # r |u|^2: it settles off the reference, trading position for force
    assert abs(held[0]) < 1e-8 and abs(held[1]) < 1e-8


def test_auto_weights_cap_the_bandwidth_of_light_joints_only():
    from controller.koopman_mpc import BANDWIDTH_PERIODS, R_FLOOR, auto_weights

    model = load_model(ROOT / "models/fr3_momentum.npz")
    r, du = auto_weights(model, 1e4, model.dt)
    g = np.abs(np.diag((model.C @ model.A @ model.B)[:7])) / model.dt ** 2
    bandwidth = (1e4 * g * g / r) ** 0.25
    cap = 2 * np.pi / (BANDWIDTH_PERIODS * model.dt)
    assert np.all(bandwidth <= cap * (1 + 1e-9))
    assert r[0] == R_FLOOR and r[6] > 100 * R_FLOOR  # the shoulder keeps the floor; the light wrist is capped
    np.testing.assert_allclose(du, 10 * r)
