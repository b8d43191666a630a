"""RAL: the nonlinear ESO, the saturation filter, the active-learning choice and the ral kind in the real loop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from controller.blocks.neso import NonlinearEso, fal
from controller.blocks.saturation import SaturationFilter
from controller.koopman.active import Candidate, candidate_from_scenario, disagreement, select
from controller.koopman.linearized import linearized_model
from controller.koopman.model import KoopmanModel, save_model
from harness.contract import vocabulary as vocab
from harness.contract.paths import Hypotrochoid
from harness.log.reader import read_log
from harness.model.dynamics import pin_robot
from harness.model.ik import joint_reference
from harness.model.robots import load_robot
from harness.run.collect import trajectory_scenario
from harness.run.runner import run_scenario

ROBOT = load_robot("serial_3r")
DT = 0.01


# ---------------------------------------------------------------- the observer


def test_fal_is_the_power_law_outside_delta_and_the_line_inside():
    e = np.array([-0.5, -0.01, -0.001, 0.0, 0.002, 0.01, 0.3])
    d, a = 0.01, 0.5
    want = np.where(np.abs(e) > d, np.abs(e) ** a * np.sign(e), e / d ** (1 - a))
    np.testing.assert_allclose(fal(e, a, d), want)
    # continuous at the edge, and alpha = 1 is the identity
    assert fal(np.array([d]), a, d)[0] == pytest.approx(d ** a)
    np.testing.assert_allclose(fal(e, 1.0, d), e)


def _double_integrator(eso: NonlinearEso, f_of_t, b: float = 2.0, seconds: float = 4.0, sub: int = 200):
    """q'' = b u + f(t) under a PD, integrated finely (semi-implicit Euler, ``sub`` substeps per control period),
    independently of the observer; the observer gets q and the known part b u dt. Returns (t, f, f_hat, z)."""
    q, v = 0.3, 0.0
    h = DT / sub
    ts, fs, fh, zs = [], [], [], []
    for k in range(int(seconds / DT)):
        t = k * DT
        f_hat = eso.correct(np.array([q]))
        ts.append(t), fs.append(f_of_t(t)), fh.append(f_hat[0]), zs.append(eso.z[:, 0].copy())
        u = -40.0 * q - 10.0 * v  # the loop need not cancel f: the observer is judged alone
        for j in range(sub):
            v += h * (b * u + f_of_t(t + j * h))
            q += h * v
        eso.predict(np.array([b * u * DT]))
    return np.array(ts), np.array(fs), np.array(fh), np.array(zs)


def test_the_eso_converges_on_a_constant_and_a_ramp_disturbance():
    const = lambda t: 3.0  # noqa: E731
    t, f, f_hat, _ = _double_integrator(NonlinearEso(1, 30.0, DT, extended=2, delta=0.01), const)
    late = t > 1.5
    assert np.max(np.abs(f_hat[late] - 3.0)) < 0.03 * 3.0

    ramp = lambda t: 2.0 + 5.0 * t  # noqa: E731
    t, f, f_hat, z = _double_integrator(NonlinearEso(1, 30.0, DT, extended=2, delta=0.01), ramp)
    late = t > 2.0
    # two extended states: f and f' are both states, so the ramp is followed without a lag
    assert np.max(np.abs(f_hat[late] - f[late])) < 0.1
    np.testing.assert_allclose(z[late, 3], 5.0, atol=0.1)
    # one extended state (Han's third-order ESO) lags a ramp: the higher order is what removes it
    _, _, f_hat3, _ = _double_integrator(NonlinearEso(1, 30.0, DT, extended=1, delta=0.01), ramp)
    assert np.mean(np.abs(f_hat3[late] - f[late])) > 5 * np.mean(np.abs(f_hat[late] - f[late]))


# ---------------------------------------------------------------- the filter


def test_the_saturation_filter_never_lets_a_command_past_the_torque_or_rate_limit():
    rng = np.random.default_rng(3)
    tau_max = np.array([50.0, 20.0, 5.0])
    filt = SaturationFilter(tau_max, 1000.0, DT)
    prev = None
    for k in range(2000):
        wanted = rng.normal(0, 60, 3) * (10 if k % 7 == 0 else 1)  # often beyond both limits
        if k % 97 == 0:
            wanted[1] = np.nan
        u = filt.apply(wanted)
        assert np.all(np.isfinite(u))
        assert np.all(np.abs(u) <= tau_max)
        if prev is not None:
            assert np.all(np.abs(u - prev) <= 1000.0 * DT + 1e-9)
        prev = u
    # a command within both limits goes out unchanged
    inside = np.clip(prev + np.array([0.5, -0.5, 0.5]), -tau_max + 1, tau_max - 1)
    assert np.all(np.abs(inside - prev) <= 1000.0 * DT)
    np.testing.assert_array_equal(filt.apply(inside), inside)


# ---------------------------------------------------------------- active learning's choice


def _ensemble(n: int) -> list[KoopmanModel]:
    """Explicit-state models that disagree: the linearisation at different poses, gains scaled differently."""
    out = []
    for e in range(n):
        q0 = np.array([0.0, 0.4 + 0.3 * e, -0.6 + 0.2 * e])
        m = linearized_model(ROBOT, q0, DT, "nlk")
        m.B[:] *= 1.0 + 0.3 * e
        out.append(m)
    return out


def _direct_score(models, pr, cand: Candidate, steps: int) -> float:
    """The module doc's score, one candidate at a time, unbatched: the check on the batched code."""
    from controller.excitation import ExcitationConfig, ExcitationController

    ctrl = ExcitationController(ExcitationConfig.model_validate(cand.controller), pr, DT, cand.seed)
    nq = ROBOT.nq
    x = np.r_[cand.q0, cand.dq0]
    tot = 0.0
    for k in range(steps):
        u = ctrl.step(x[:nq], x[nq:], None, None, None, k=k)
        preds = np.array([m.C @ m.step(m.lift(x), u) for m in models])
        tot += float(np.sum(np.var(preds / models[0].x_scale, axis=0)))
        x = preds.mean(axis=0)
        x[:nq] = np.clip(x[:nq], ROBOT.q_min, ROBOT.q_max)
        x[nq:] = np.clip(x[nq:], -np.asarray(ROBOT.dq_max), ROBOT.dq_max)
    return tot / steps


def test_selection_picks_the_candidates_the_ensemble_disagrees_on_most():
    pr = pin_robot(ROBOT)
    models = _ensemble(3)
    idx = list(range(10))
    cands = [candidate_from_scenario(i, trajectory_scenario("serial_3r", "actuated", i, 5, 60, 100.0)) for i in idx]
    scores = disagreement(models, pr, cands, 60, DT)
    direct = np.array([_direct_score(models, pr, c, 60) for c in cands])
    np.testing.assert_allclose(scores, direct, rtol=1e-9)
    assert len(set(np.round(scores, 12))) == len(scores)  # the test means something only if they differ
    chosen = select(scores, idx, 3)
    assert chosen == sorted(np.argsort(-direct)[:3].tolist())
    # agreeing models score zero
    same = [models[0], models[0]]
    assert np.all(disagreement(same, pr, cands[:2], 20, DT) == 0)


def test_active_learning_collects_exactly_the_chosen_trajectories_through_the_real_loop(tmp_path):
    from controller.koopman.model import load_model
    from controller.koopman.train import TrainConfig
    from harness.cli.active import ACTIVE_LOG, active_learn
    from harness.log.manifest import Manifest

    out = tmp_path / "data"
    cfg = TrainConfig(epochs=1, batch=256, seed=0, gain_prior="none", loss_weight="state", lr_min=None, lstsq="none")
    rec = active_learn("serial_3r", out, tmp_path / "m.npz", cfg, seed_trajectories=3, per_round=1, budget=4, pool=7,
                       ensemble=2, round_epochs=1, data_seed=4, steps=40, rate_hz=100.0, jobs=2, say=lambda s: None)
    (rnd,) = rec["rounds"]
    scores = {int(k): v for k, v in rnd["scores"].items()}
    assert sorted(scores) == [3, 4, 5, 6]  # the pool less the seed set
    best = max(scores, key=lambda i: (scores[i], -i))
    assert rnd["chosen"] == [best]
    man = Manifest.load(out)
    assert [t.index for t in man.trajectories] == [0, 1, 2, best]  # the seed set kept, the chosen one added
    assert all(t.outcome == "finished" and (out / t.log).exists() for t in man.trajectories)
    # what was run is trajectory `best` of the data seed, as hil collect makes it
    sc = yaml.safe_load((out / man.trajectories[-1].scenario).read_text())
    assert sc == trajectory_scenario("serial_3r", "actuated", best, 4, 40, 100.0)
    assert (out / ACTIVE_LOG).exists()
    model = load_model(tmp_path / "m.npz")
    assert model.kind == "nlk" and model.meta["active_learning"]["chosen"] == [best]


# ---------------------------------------------------------------- the ral kind in the loop

REF = joint_reference(ROBOT, Hypotrochoid(c=0.05, period_s=10.0, centre=(0.55, 0.0, 0.25)), np.arange(201) * DT)


def _ral_scenario(tmp_path: Path, name: str, compensation: bool, disturbances, model: str | None = None) -> Path:
    if model is None:
        model = "nlk.npz"
        save_model(linearized_model(ROBOT, REF.q[0], DT, "nlk"), tmp_path / model)
    data = {
        "name": name, "robot": "serial_3r", "duration_s": 2.0, "control_rate_hz": 100, "clock": "lockstep",
        "controller": {"kind": "ral", "model": model, "compensation": compensation, "r_weight": 0.01,
                       "du_weight": 0.1, "omega": 30.0},
        "path": {"kind": "hypotrochoid", "c": 0.05, "period_s": 10, "centre": [0.55, 0.0, 0.25]},
        "disturbances": disturbances,
    }
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_ral_tracks_under_a_constant_torque_and_its_compensation_is_what_does_it(tmp_path):
    d2 = [{"kind": "joint_torque", "torque": [10, 10, 10], "onset_s": 0.5}]
    ral = run_scenario(_ral_scenario(tmp_path, "ral", True, d2), out=tmp_path / "runs")
    mpc = run_scenario(_ral_scenario(tmp_path, "mpc", False, d2), out=tmp_path / "runs")
    assert ral.outcome == mpc.outcome == vocab.FINISHED
    assert ral.metrics["ee_rmse_m"] < 0.02
    assert ral.metrics["ee_rmse_m"] < mpc.metrics["ee_rmse_m"] / 3
    log = read_log(ral.log_path)
    u = log.commands.effort
    assert np.all(np.abs(u) <= ROBOT.tau_max)
    assert np.max(np.abs(np.diff(u, axis=0))) <= 1000.0 * DT + 1e-9  # the filter's rate limit
    # the estimate on the wire is the disturbance torque: about the injected 10 Nm per joint at the end
    d = log.estimates.disturbance[:, 3:]
    np.testing.assert_allclose(d[-20:].mean(axis=0), [10, 10, 10], atol=1.5)


def test_a_bad_ral_model_file_is_a_clear_error_naming_the_file(tmp_path, capsys):
    from harness.cli.main import main

    bad = tmp_path / "broken.npz"
    bad.write_bytes(b"not a model")
    assert main(["run", str(_ral_scenario(tmp_path, "bad", True, [], model=bad.name))]) == 2
    err = capsys.readouterr().err
    assert "broken.npz" in err and "Traceback" not in err
    # a momentum model is a model file, but not one RAL's [q, dq] observer can use
    save_model(linearized_model(ROBOT, REF.q[0], DT, "momentum"), tmp_path / "mom.npz")
    assert main(["run", str(_ral_scenario(tmp_path, "mom", True, [], model="mom.npz"))]) == 2
    err = capsys.readouterr().err
    assert "mom.npz" in err and "nlk" in err


def test_collect_needs_trajectories_or_indices(tmp_path, capsys):
    from harness.cli.main import main

    assert main(["collect", "--robot", "serial_3r", "--out", str(tmp_path / "d")]) == 2
    assert "--indices" in capsys.readouterr().err
