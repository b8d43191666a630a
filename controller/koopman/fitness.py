"""Is a trained model fit to control the arm? Figures from held-out runs, before anybody wires it into a run.

numpy and pinocchio only (no torch), so it also judges a model file long after training.

- **Input gain.** A torque u moves q two steps later by dt^2 M(q)^-1 u (the momentum model's known B puts
  dt u into p, p moves q by dt M^-1 p; NLK's B puts dt M^-1 u into dq). The model's own response is
  (C A B)[q rows], a constant. Per joint, the ratio of its diagonal to the arm's dt^2 M(q)^-1 over the
  held-out poses (median). An MPC plans with this gain: at 0.1x it pushes ten times too hard and the
  joint chatters or runs to its stop. Fit: every ratio within [0.5, 2].
  A scheduled model (``gain: scheduled``, controller.koopman.model) takes dt M(q)^-1 at each pose, so its
  ratio is the same figure at the pose itself; ``gain_span`` says, per joint, how far the arm's own gain
  ranges over the poses (max / min): past the band's width (4x) no constant gain is fit at every pose.
- **Prediction.** q error after one step and after 1 s of open-loop rollout with the recorded torques,
  per joint, against how far q actually moved in that time (a model that says "q stays" scores 1).
  Reported, not judged: under the gain prior (the default) the lifted part of A was fit around the learned
  gain, so open-loop prediction is poor by construction and the GESO absorbs the remainder; what decides
  is the gain and the closed loop (measured on the panda: 1 s errors of 10-100x with 6 mm tracking; the
  same data without the prior predicts at ~1-3x and tracks at 1 m).
- **Closed loop.** A short tracking run through the real loop with default settings (run by ``hil
  train``, harness.cli.koopman): its checks and its EE RMSE against ``closed_loop_bar``: 10 mm, and 2 % of
  the reach on an arm under 0.5 m (10 mm is 2 % of a metre-long arm's reach, 3 % of the SO-101's).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from controller.koopman.dataset import Dataset
from controller.koopman.model import KoopmanModel, to_state

GAIN_BAND = (0.5, 2.0)
OPEN_LOOP_S = 1.0
CLOSED_LOOP_RMSE_M = 0.01
POSES = 500  # held-out poses for the gain ratio
SMALL_ARM_M, SMALL_ARM_SHARE = 0.5, 0.02  # under this reach the bar is this share of it


def closed_loop_bar(reach_m: float) -> float:
    """The EE RMSE a fit model's closed loop keeps within on an arm of this reach (harness.model.ik.arm_reach)."""
    return min(CLOSED_LOOP_RMSE_M, SMALL_ARM_SHARE * reach_m) if reach_m < SMALL_ARM_M else CLOSED_LOOP_RMSE_M


@dataclass
class Fitness:
    joints: list[str]
    gain_ratio: list[float]  # per joint: the model's q response to u over the arm's dt^2 M(q)^-1
    one_step_error: list[float]  # per joint: RMS q error after one step / RMS one-step change of q
    open_loop_error: list[float]  # per joint: RMS q error after OPEN_LOOP_S / RMS change of q over it
    open_loop_s: float
    gain: str = "constant"  # the model's q <- p block: constant (the paper's) or scheduled (dt M(q)^-1)
    gain_span: list[float] = field(default_factory=list)  # per joint: max / min of the arm's gain over the poses
    closed_loop: dict | None = None  # {"ee_rmse_m", "passed", "failed_checks", "run_dir"} or {"error"}
    reasons: list[str] = field(default_factory=list)  # why unfit; empty: fit
    # hil train's fallback: the constant-gain model's report this one replaced ({"tried": ...}: the scheduled
    # one's, that was not fit either)
    fallback_from: dict | None = None

    @property
    def fit(self) -> bool:
        return not self.reasons

    def as_dict(self) -> dict:
        return {**asdict(self), "fit": self.fit}


def assess(model: KoopmanModel, held_out: Dataset, pr) -> Fitness:
    """Gain and prediction figures of ``model`` on ``held_out`` (``pr``: harness.model.dynamics.PinRobot)."""
    nq, dt = model.m, model.dt
    joints = list(pr.robot.joint_names)
    if model.bilinear:
        nan = [float("nan")] * nq
        return Fitness(joints, nan, nan, nan, OPEN_LOOP_S,
                       reasons=["an NBK (bilinear) model cannot drive koopman_mpc's linear MPC"])
    qs = np.concatenate([t.q for t in held_out.trajectories])
    pick = np.random.default_rng(0).choice(len(qs), min(POSES, len(qs)), replace=False)
    m_invs = _inverse_inertias(pr, qs[pick])
    arm = np.array([np.diag(m) for m in m_invs]) * dt * dt
    # the model's q response to u two steps on, (C A B)[q rows], at each pose (the same everywhere if constant)
    gain = np.array([np.diag((model.C @ model.at_pose(m) @ model.B)[:nq]) for m in m_invs])
    ratio = np.median(gain / arm, axis=0)
    span = arm.max(axis=0) / arm.min(axis=0)

    horizon = max(1, int(round(OPEN_LOOP_S / dt)))
    step_err, step_move, long_err, long_move = [], [], [], []
    for t in held_out.trajectories:
        x = to_state(model.state, t.q, t.dq, pr)
        pred1 = _rollouts(model, x[:-1], t.u, 1, pr=pr)
        step_err.append(pred1[:, :nq] - x[1:, :nq])
        step_move.append(x[1:, :nq] - x[:-1, :nq])
        starts = np.arange(0, len(t.u) - horizon + 1, horizon)
        if len(starts):
            pred = _rollouts(model, x[starts], t.u, horizon, starts, pr=pr)
            long_err.append(pred[:, :nq] - x[starts + horizon, :nq])
            long_move.append(x[starts + horizon, :nq] - x[starts, :nq])
    one = _rms(np.concatenate(step_err)) / _rms(np.concatenate(step_move))
    if long_err:
        far = _rms(np.concatenate(long_err)) / _rms(np.concatenate(long_move))
    else:
        far = np.full(nq, np.nan)

    reasons = []
    lo, hi = GAIN_BAND
    for j in np.flatnonzero(_outside_band(ratio)):
        why = (f"; the arm's own ranges {span[j]:.3g}x over the poses, more than a constant gain can follow"
               if span[j] > hi / lo else "")
        reasons.append(f"input gain of {joints[j]} is {ratio[j]:.3g}x the arm's dt^2 M(q)^-1 (fit: {lo:g}..{hi:g}x): "
                       f"an MPC would {'over' if ratio[j] < 1 else 'under'}-drive it{why}")
    if not np.all(np.isfinite(far)) and long_err:
        reasons.append(f"the {OPEN_LOOP_S:g} s open-loop prediction is not finite: the model diverges")
    return Fitness(joints, _floats(ratio), _floats(one), _floats(far), OPEN_LOOP_S, model.gain, _floats(span),
                   reasons=reasons)


def gain_unfit(fitness: Fitness) -> bool:
    """Whether some joint's input gain is outside the band (what a scheduled gain answers)."""
    return bool(np.any(_outside_band(np.asarray(fitness.gain_ratio))))


def _outside_band(ratio: np.ndarray) -> np.ndarray:
    lo, hi = GAIN_BAND
    return (ratio < lo) | (ratio > hi)


def judge_closed_loop(fitness: Fitness, ee_rmse_m: float, failed_checks: list[str], run_dir: str,
                      bar_m: float = CLOSED_LOOP_RMSE_M) -> None:
    fitness.closed_loop = {"ee_rmse_m": ee_rmse_m, "passed": not failed_checks and ee_rmse_m <= bar_m,
                           "failed_checks": failed_checks, "run_dir": run_dir, "bar_m": bar_m}
    if failed_checks:
        fitness.reasons.append(f"closed-loop run failed its checks: {', '.join(failed_checks)} ({run_dir})")
    elif not ee_rmse_m <= bar_m:
        fitness.reasons.append(f"closed-loop EE RMSE {ee_rmse_m * 1e3:.1f} mm > {bar_m * 1e3:.3g} mm ({run_dir})")


def format_fitness(f: Fitness) -> str:
    lines = [f"fitness for control: {'FIT' if f.fit else 'UNFIT'} ({f.gain} input gain"
             f"{': dt M(q)^-1 at the pose' if f.gain == 'scheduled' else ''})",
             f"  {'joint':<24} {'gain ratio':>10} {'1-step err':>10} {f'{f.open_loop_s:g} s err':>10}"]
    for j, name in enumerate(f.joints):
        lines.append(f"  {name:<24} {f.gain_ratio[j]:10.3g} {f.one_step_error[j]:10.3g} {f.open_loop_error[j]:10.3g}")
    if f.gain_span:
        lines.append(f"  the arm's own gain ranges {min(f.gain_span):.3g}x..{max(f.gain_span):.3g}x over the poses "
                     "(max / min, per joint)")
    lines.append(f"  (gain ratio: the model's input gain over the arm's, fit {GAIN_BAND[0]:g}..{GAIN_BAND[1]:g}; "
                 "errors: q error over q's own motion in that time, for information)")
    cl = f.closed_loop
    if cl is not None:
        if "error" in cl:
            lines.append(f"  closed loop: not run: {cl['error']}")
        else:
            lines.append(f"  closed loop: EE RMSE {cl['ee_rmse_m'] * 1e3:.2f} mm "
                         f"({'pass' if cl['passed'] else 'FAIL'}; limit {cl.get('bar_m', CLOSED_LOOP_RMSE_M) * 1e3:.3g} mm) "
                         f"in {cl['run_dir']}")
    lines.extend(f"  unfit: {r}" for r in f.reasons)
    return "\n".join(lines)


def _inverse_inertias(pr, qs: np.ndarray) -> np.ndarray:
    """M(q)^-1 at each pose (T, m, m)."""
    from harness.model.dynamics import inverse_mass_matrix

    return np.array([inverse_mass_matrix(pr, q) for q in qs])


def _rollouts(model: KoopmanModel, x0: np.ndarray, u: np.ndarray, h: int, starts: np.ndarray | None = None,
              pr=None) -> np.ndarray:
    """x after h steps from each x0 (batch), the recorded u from each start (default: 0, 1, 2, ...); a
    scheduled model at each predicted pose (``pr``: the arm)."""
    starts = np.arange(len(x0)) if starts is None else starts
    z = model.lift(x0)
    for k in range(h):
        z = model.step(z, u[starts + k], _inverse_inertias(pr, z[:, :model.m]) if model.scheduled else None)
    return z @ model.C.T


def _rms(a: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(a * a, axis=0))


def _floats(a: np.ndarray) -> list[float]:
    return [float(v) for v in a]
