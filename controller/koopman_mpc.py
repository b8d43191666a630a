"""The paper's controller: Koopman model + linear GESO + linear MPC (PIQP).

Each step: x from the measured state (momentum [q, M(q) dq] or explicit
[q, dq], as the model says), z = lift(x); the GESO corrects its estimate with
x; the MPC plans over the horizon with pinv(C) d_hat dt inside the prediction;
the first input is applied and the GESO predicts the next state with it. The
controller only ever uses numpy, pinocchio (for M(q)) and PIQP: no torch.

A scheduled model (controller.koopman.model: q rows dt M(q)^-1 at the pose) has
one MPC per operating point of the reference, built here before the run
(controller.koopman.schedule); each step plans with the point nearest the
measured pose.
"""

from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from controller.base import Controller, StepInfo
from controller.blocks.geso import Geso
from controller.blocks.mpc import LinearMpc
from controller.koopman.model import KoopmanModel, ModelFileError, load_model
from controller.koopman.schedule import choose, operating_points
from harness.contract import vocabulary as vocab
from harness.contract.controllers import ControllerConfig, register_controller
from harness.contract.reference import JointReference
from harness.model.dynamics import (PinRobot, inverse_dynamics, inverse_mass_diagonal, inverse_mass_matrix, mass_matrix,
                                    momentum, pin_robot)


class KoopmanMpcSettings(ControllerConfig):
    """The MPC's options on a learned Koopman model, shared by every kind built on it (koopman_mpc, ral).

    Cost: q_weight |q - q_ref|^2 + p_weight |second half of x - its reference|^2 + r_weight |u|^2
    per step over the horizon; the second half of x is the momentum M(q) dq for a momentum model
    and dq for NLK.
    """

    file_fields: ClassVar[tuple[str, ...]] = ("model",)
    model: str = Field(..., description="model file from hil train; a relative path is relative to the scenario file")
    horizon: int = Field(20, ge=1, le=200, description="prediction horizon S, steps")
    blocks: list[int] | None = Field(None, description="move blocking: inputs held for these many steps; sum = horizon")
    q_weight: float = Field(1e4, ge=0)
    p_weight: float = Field(1.0, ge=0)
    # "auto" (the default): per joint, from the model's own input gain (see auto_weights), and the torque is
    # weighed by its distance from the reference's inverse dynamics less the estimated disturbance, not from
    # zero: r |u|^2 trades position for the torque that holds the arm up (10 mm on a UR5 at r = 0.01).
    # Numbers give the paper's cost: r |u|^2, one weight for every joint.
    r_weight: float | Literal["auto"] = Field("auto", description="torque weight, 1/Nm^2, or auto")
    du_weight: float | Literal["auto"] = Field("auto", description="weight on the torque's change per step, 1/Nm^2 "
                                               "(0: the paper's cost), or auto")
    joint_limits: bool = Field(True, description="constrain the predicted joint positions to the robot's limits")
    delay_ms: float | Literal["auto"] = Field("auto", description="plan from the state predicted this far ahead "
                                              "with the input in force: the state->torque latency, ms; auto: as "
                                              "measured during the run (controller.blocks.latency), 0 until measured")
    limit_stride: int = Field(5, ge=1, description="bound the predicted joint positions every this many steps")
    eps: float = Field(1e-6, gt=0, description="solver tolerance (absolute and relative)")
    max_iter: int = Field(50, ge=1)

    def preflight(self, robot, dt: float) -> None:
        model = load_model(self.model, robot=robot.arm, dt=dt)  # ModelFileError names the file and the mismatch
        if model.bilinear:
            raise ModelFileError(f"{self.model}: an NBK (bilinear) model cannot drive a linear MPC; use momentum or nlk")

    @model_validator(mode="after")
    def _blocks(self):
        if self.blocks is not None and (sum(self.blocks) != self.horizon or min(self.blocks) < 1):
            raise ValueError(f"blocks {self.blocks} must be positive and sum to horizon {self.horizon}")
        return self


class KoopmanMpcConfig(KoopmanMpcSettings):
    """Linear MPC (PIQP) on a learned Koopman model, the linear GESO's estimate inside its prediction.
    Gains k1/k2: the paper uses 40/800 in simulation, 100/2000 on the FR3; auto (the default) is the paper's
    40/800 for a constant-gain model and, for a scheduled one, the observer error's poles at 0.6 +- 0.4i
    whatever the rate (80/3200 at 100 Hz; see observer_gains)."""

    kind: Literal["koopman_mpc"] = "koopman_mpc"
    observer: bool = Field(True, description="use the GESO's disturbance estimate in the prediction")
    k1: float | Literal["auto"] = Field("auto", description="GESO gain on the state error, 1/s, or auto")
    k2: float | Literal["auto"] = Field("auto", description="GESO gain of the disturbance estimate, 1/s^2, or auto")

    @model_validator(mode="after")
    def _gains(self):
        for name in ("k1", "k2"):
            v = getattr(self, name)
            if v != "auto" and not v > 0:
                raise ValueError(f"{name} {v} must be positive")
        return self


PAPER_GAINS = (40.0, 800.0)  # the GESO's k1/k2 in the paper's simulations
SCHEDULED_OBSERVER_DT_K1, SCHEDULED_OBSERVER_DT2_K2 = 0.8, 0.32  # dt k1 and dt^2 k2: error poles 0.6 +- 0.4i


def observer_gains(k1: float | str, k2: float | str, model: KoopmanModel, dt: float) -> tuple[float, float]:
    """The GESO's gains: the given ones, or auto's.

    Auto for a scheduled model: dt k1 = 0.8, dt^2 k2 = 0.32 (the error dynamics [[1 - dt k1, -1], [dt^2 k2, 1]]
    have poles 0.6 +- 0.4i, against 0.8 +- 0.2i for the paper's 40/800 at 100 Hz). Measured (bench/new_arm.py's
    arms at 100 Hz under 20 % of the smallest torque limit, EE RMSE): the SO-101 11.5 -> 8.5 mm, the UR10 6.0
    -> 4.5, the UR3 3.3 -> 2.1, the Kinova 2.2 -> 1.9, the Z1 0.8 -> 0.5; 100/5000 is worse again (SO-101
    9.5 mm) and 120/7200 diverges. A constant gain keeps the paper's: its prediction error is larger, and a
    faster observer passes more of it on.
    """
    if model.scheduled:
        auto = (SCHEDULED_OBSERVER_DT_K1 / dt, SCHEDULED_OBSERVER_DT2_K2 / (dt * dt))
    else:
        auto = PAPER_GAINS
    return (auto[0] if k1 == "auto" else float(k1)), (auto[1] if k2 == "auto" else float(k2))


R_FLOOR = 0.01  # auto weights: the torque weight of a joint below the bandwidth cap (the default 3R scenario's)
BANDWIDTH_PERIODS = 4  # auto weights: no joint's bandwidth above 2 pi / (this many control periods)
DU_OVER_R = 10.0  # auto weights: the rate weight over the torque weight (the default 3R scenario's ratio)
# a scheduled gain is the arm's own (within the schedule's 15 %), not a learned constant off by up to 2x, so its
# loop may be faster: no joint's bandwidth above 2 pi / (2.5 periods), and a rate weight equal to the torque's
SCHEDULED_BANDWIDTH_PERIODS = 2.5
SCHEDULED_DU_OVER_R = 1.0


def auto_weights(model: KoopmanModel, q_weight: float, dt: float, A: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Torque and torque-rate weights per joint from the model's input gain.

    For joint j seen as a double integrator q'' = g_j u (g_j: the model's two-step q response to u over
    dt^2, i.e. its M(q)^-1 diagonal), a q_weight on the position error and r_j on the torque give a
    closed-loop bandwidth of (q_weight g_j^2 / r_j)^(1/4). One r for all joints gives a light wrist (g 100x
    a shoulder's) ten times the shoulder's bandwidth, past the loop's Nyquist rate, where any error in the
    learned gain becomes full-limit chatter. So r_j = max(R_FLOOR, q_weight g_j^2 / w^4), w = 2 pi /
    (BANDWIDTH_PERIODS dt): a quarter of the control rate (157 rad/s at 100 Hz) caps every joint, and the
    heavy joints keep R_FLOOR. Measured (bench/new_arm.py's arms, 10 s hypotrochoid): one bandwidth of 1/20
    of the rate for every joint (no floor) made the panda sluggish (36 mm); no cap (R_FLOOR everywhere) let
    the UR5 and the panda under 10 Nm diverge (about 1 m). ``A``: the model's at the pose planned at (a
    scheduled model's; default: the file's).

    A scheduled model's cap is SCHEDULED_BANDWIDTH_PERIODS and its rate weight SCHEDULED_DU_OVER_R r.
    Measured (bench/new_arm.py's arms, scheduled gains, 10 s hypotrochoid under 20 % of the smallest torque
    limit): the constant gain's 4 periods and 10 r left the UR10 at 24 mm, the UR3 at 14 and the SO-101 at 41;
    2.5 periods and 1 r give 6.0, 3.3 and 11.5, and every other arm improves too (Kinova 5.7 -> 2.2 mm, Z1
    1.9 -> 0.8); on the SO-101 3 periods with 0.3 r give 12.8 mm and 2 periods with 0.3 r 15.5. A constant
    gain at 3 periods and 1 r runs away on the Z1 (64 mm): its error needs the margin.
    """
    nq = model.m
    g = np.abs(np.diag((model.C @ (model.A if A is None else A) @ model.B)[:nq])) / (dt * dt)
    g = np.where(g > 0, g, np.max(g) if np.any(g > 0) else 1.0)
    periods, du_over_r = ((SCHEDULED_BANDWIDTH_PERIODS, SCHEDULED_DU_OVER_R) if model.scheduled
                          else (BANDWIDTH_PERIODS, DU_OVER_R))
    w = 2 * np.pi / (periods * dt)
    r = np.maximum(R_FLOOR, q_weight * g * g / w ** 4)
    return r, du_over_r * r


MAX_DELAY_STEPS = 2.0  # beyond two control periods the loop is broken (the watchdog's business), not one to plan through


@register_controller(KoopmanMpcConfig)
class KoopmanMpcController(Controller):
    # a subclass whose prediction has a known per-step term (KGP's GP mean) sets this and _plan_offsets
    OFFSETS: ClassVar[bool] = False

    @classmethod
    def from_config(cls, config: KoopmanMpcConfig, robot, *, dt: float, seed: int,
                    ref: JointReference | None = None) -> "KoopmanMpcController":
        if ref is None:
            raise ValueError("koopman_mpc looks ahead along the reference: it needs ref")
        return cls(config, pin_robot(robot), ref, dt)

    def __init__(self, spec: KoopmanMpcConfig, pr: PinRobot, ref: JointReference, dt: float,
                 model: KoopmanModel | None = None) -> None:
        robot = pr.robot
        self.model = model or load_model(spec.model, robot=robot.arm, dt=dt)
        if self.model.bilinear:
            raise ValueError(f"{spec.model}: an NBK (bilinear) model cannot drive a linear MPC; use momentum or nlk")
        self.pr = pr
        self.spec = spec
        self.momentum = self.model.state == "momentum"
        nq = robot.nq
        n = 2 * nq
        S = spec.horizon
        self.S = S
        self.dt = dt
        if self.model.scheduled:  # the MPC at each operating point along the reference, built now (schedule.py)
            diagonals = np.array([inverse_mass_diagonal(pr, q) for q in ref.q])
            kept, self._tolerance = operating_points(diagonals)
            self._points = diagonals[kept]
            plans = [self._plan_at(self.model.at_pose(inverse_mass_matrix(pr, ref.q[i]))) for i in kept]
        else:
            plans = [self._plan_at(self.model.A)]
        self._plans = plans
        self._point = 0
        self._A, self.mpc, self.weights = plans[0]
        self.geso = Geso(n, *observer_gains(spec.k1, spec.k2, self.model, dt), dt) if spec.observer else None
        # the reference in the model's state coordinates, once: x_ref = [q_ref, M(q_ref) dq_ref] or [q_ref, dq_ref]
        second = [momentum(pr, q, v) for q, v in zip(ref.q, ref.dq)] if self.momentum else ref.dq
        self.x_ref = np.hstack([ref.q, np.asarray(second)])
        # padded past the end by the horizon and the longest delay planned for (the reference then holds still)
        tail = S + int(MAX_DELAY_STEPS) + 1
        self._pad = np.vstack([self.x_ref, np.repeat(self.x_ref[-1:], tail, axis=0)])
        self._x_ref_ahead = np.zeros((S, n))
        self._tau_pad = None
        if spec.r_weight == "auto":  # the reference's inverse dynamics, padded like x_ref
            tau = np.array([inverse_dynamics(pr, q, v, a) for q, v, a in zip(ref.q, ref.dq, ref.ddq)])
            self._tau_pad = np.vstack([tau, np.repeat(tau[-1:], tail, axis=0)])
            self._tau_ahead = np.zeros((S, nq))
            self._u_ref = np.zeros((S, nq))  # the step's torque reference, reused: the step allocates no array
        self._e = np.zeros(self.model.N)
        self._A_x = np.ascontiguousarray(self.model.C @ self._A)
        self._B_x = np.ascontiguousarray(self.model.C @ self.model.B)
        self._x = np.zeros(n)
        self.info: StepInfo | None = None
        self._u_prev: np.ndarray | None = None
        # auto: the controller process sets plan_delay_s before each step from the measured latency
        self.latency_aware = spec.delay_ms == "auto"
        self.plan_delay_s = 0.0 if self.latency_aware else spec.delay_ms / 1e3

    def _plan_at(self, A: np.ndarray) -> tuple[np.ndarray, LinearMpc, dict]:
        """The MPC on the model with this A (its own at a pose, for a scheduled model), with its weights."""
        spec, robot, nq = self.spec, self.pr.robot, self.pr.robot.nq
        r_w, du_w = auto_weights(self.model, spec.q_weight, self.dt, A)
        if spec.r_weight != "auto":
            r_w = np.full(nq, float(spec.r_weight))
        if spec.du_weight != "auto":
            du_w = np.full(nq, float(spec.du_weight))
        mpc = LinearMpc(
            A, self.model.B, self.model.C, horizon=self.S,
            q_weight=np.r_[np.full(nq, spec.q_weight), np.full(nq, spec.p_weight)],
            r_weight=r_w, u_min=-robot.tau_max, u_max=robot.tau_max,
            q_min=robot.q_min if spec.joint_limits else None, q_max=robot.q_max if spec.joint_limits else None,
            blocks=spec.blocks, eps=spec.eps, max_iter=spec.max_iter, limit_stride=spec.limit_stride,
            du_weight=du_w, offsets=self.OFFSETS)
        return A, mpc, {"r_weight": r_w, "du_weight": du_w}

    def _schedule(self, q: np.ndarray) -> None:
        """Plan with the operating point nearest the measured pose (a scheduled model; schedule.choose)."""
        i = choose(inverse_mass_diagonal(self.pr, q), self._points, self._point, self._tolerance)
        if i == self._point:
            return
        previous = self.mpc
        self._point = i
        self._A, self.mpc, self.weights = self._plans[i]
        self.mpc._prev = previous._prev  # the plan in force carries over: a fallback shifts it, not zeros
        np.dot(self.model.C, self._A, out=self._A_x)

    def _plan_offsets(self, x: np.ndarray, k: int) -> np.ndarray | None:
        """Per-step terms (S, n) added to the predicted x along the horizon; none here."""
        return None

    def _predict_next(self, x: np.ndarray, z: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The model's x_{k+1} for the applied u (before the observer's term): C (A z + B u), C = [I, 0]."""
        return self._A_x @ z + self._B_x @ u

    def _later(self, table: np.ndarray, start: int, delay: float, out: np.ndarray) -> np.ndarray:
        """Rows start .. start+S-1 of a padded reference table, ``delay`` model steps later (linear between
        samples): a plan that starts from the state ``delay`` ahead tracks the reference from then on, not a
        reference that lags it by the latency."""
        whole, frac = divmod(delay, 1.0) if delay > 0 else (0.0, 0.0)
        i = start + int(whole)
        rows = table[i:i + self.S]
        if frac == 0.0:
            return rows
        np.multiply(rows, 1.0 - frac, out=out)
        out += frac * table[i + 1:i + 1 + self.S]
        return out

    def state(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        self._x[: len(q)] = q
        self._x[len(q):] = momentum(self.pr, q, dq) if self.momentum else dq
        return self._x

    def step(self, q, dq, q_ref=None, dq_ref=None, ddq_ref=None, k: int = 0) -> np.ndarray:
        x = self.state(q, dq)
        n = len(x)
        if not np.isfinite(x).all():
            # a broken measurement must not poison the observer's memory: hold the plan, skip the update
            u = self.mpc.fallback()[0]
            self.events.append((vocab.STATE_NONFINITE, vocab.WARN, f"step {k}: non-finite state; previous plan shifted"))
            self.info = StepInfo(self.geso.d_hat.copy() if self.geso is not None else np.zeros(0),
                                 np.full(n, np.nan), 0.0, "non-finite data")
            return u
        if self.model.scheduled:
            self._schedule(q)
        z = self.model.lift(x)
        if self.geso is not None:
            d_hat = self.geso.correct(x)
            self._e[:n] = d_hat * self.dt  # pinv(C) = [I; 0] for C = [I, 0]
        z_plan = z
        delay = min(self.plan_delay_s / self.dt, MAX_DELAY_STEPS)  # in model steps
        if self._u_prev is None:
            delay = 0.0  # nothing known in force before the first command: plan from now
        if delay > 0:
            # the command takes effect that long after the state was sampled; until then the old one acts:
            # start the plan from the state then, along z+ = A z + B u + e (whole steps, then a fraction of one)
            Bu = self.model.B @ self._u_prev + self._e
            whole, frac = divmod(delay, 1.0)
            for _ in range(int(whole)):
                z_plan = self._A @ z_plan + Bu
            if frac > 0:
                z_plan = z_plan + frac * (self._A @ z_plan + Bu - z_plan)
        # the plan starts that much later too: its steps are measured against the reference as much later
        x_ref = self._later(self._pad, k + 1, delay, self._x_ref_ahead)
        u_ref = None
        if self._tau_pad is not None:
            u_ref = self._later(self._tau_pad, k, delay, self._tau_ahead)
            if self.geso is not None:  # what the estimated disturbance already supplies, the input need not
                supplied = self.geso.d_hat[n // 2:] if self.momentum else mass_matrix(self.pr, q) @ self.geso.d_hat[n // 2:]
                u_ref = np.subtract(u_ref, supplied, out=self._u_ref[: len(u_ref)])
        r = self._plan_offsets(x, k)
        res = self.mpc.solve(z_plan, self._e, x_ref, self._u_prev, u_ref, r)
        self.mpc_last = res
        u = res.plan[0]
        self._u_prev = u
        if not res.ok:
            self.events.append((vocab.SOLVER_FALLBACK, vocab.WARN,
                                f"step {k}: PIQP {res.status}; applied the previous plan shifted by one step, clamped"))
        x_next = self._predict_next(x, z, u)
        if self.geso is not None:
            self.geso.predict(x, x_next)
            x_next = x_next + self._e[:n]
        self.info = StepInfo(self.geso.d_hat.copy() if self.geso is not None else np.zeros(0), x_next,
                             res.solve_time_s, res.status)
        return u
