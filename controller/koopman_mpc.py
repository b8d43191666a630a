"""The paper's controller: Koopman model + linear GESO + linear MPC (PIQP).

Each step: x from the measured state (momentum [q, M(q) dq] or explicit
[q, dq], as the model says), z = lift(x); the GESO corrects its estimate with
x; the MPC plans over the horizon with pinv(C) d_hat dt inside the prediction;
the first input is applied and the GESO predicts the next state with it. The
controller only ever uses numpy, pinocchio (for M(q)) and PIQP: no torch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.geso import Geso
from controller.koopman.model import KoopmanModel, load_model
from controller.mpc import LinearMpc
from harness.dynamics import PinRobot, momentum
from harness.paths import JointReference
from harness.scenario import KoopmanMpc


@dataclass
class StepInfo:
    disturbance: np.ndarray  # d_hat, in x coordinates per second (for the momentum model's p rows: Nm)
    predicted_state: np.ndarray  # x_{k+1} as the MPC's model predicts it
    solve_time_s: float
    solver_status: str


class KoopmanMpcController:
    def __init__(self, spec: KoopmanMpc, pr: PinRobot, ref: JointReference, dt: float,
                 model: KoopmanModel | None = None) -> None:
        robot = pr.robot
        self.model = model or load_model(spec.model, robot=robot.name, dt=dt)
        if self.model.bilinear:
            raise ValueError(f"{spec.model}: an NBK (bilinear) model cannot drive a linear MPC; use momentum or nlk")
        self.pr = pr
        self.spec = spec
        self.momentum = self.model.state == "momentum"
        nq = robot.nq
        n = 2 * nq
        S = spec.horizon
        self.S = S
        self.mpc = LinearMpc(
            self.model.A, self.model.B, self.model.C, horizon=S,
            q_weight=np.r_[np.full(nq, spec.q_weight), np.full(nq, spec.p_weight)],
            r_weight=np.full(nq, spec.r_weight), u_min=-robot.tau_max, u_max=robot.tau_max,
            q_min=robot.q_min if spec.joint_limits else None, q_max=robot.q_max if spec.joint_limits else None,
            blocks=spec.blocks, eps=spec.eps, max_iter=spec.max_iter, limit_stride=spec.limit_stride,
            du_weight=np.full(nq, spec.du_weight))
        self.geso = Geso(n, spec.k1, spec.k2, dt) if spec.observer else None
        self.dt = dt
        # the reference in the model's state coordinates, once: x_ref = [q_ref, M(q_ref) dq_ref] or [q_ref, dq_ref]
        second = [momentum(pr, q, v) for q, v in zip(ref.q, ref.dq)] if self.momentum else ref.dq
        self.x_ref = np.hstack([ref.q, np.asarray(second)])
        self._pad = np.vstack([self.x_ref, np.repeat(self.x_ref[-1:], S, axis=0)])
        self._e = np.zeros(self.model.N)
        self._A_x = np.ascontiguousarray(self.model.C @ self.model.A)
        self._B_x = np.ascontiguousarray(self.model.C @ self.model.B)
        self._x = np.zeros(n)
        self.info: StepInfo | None = None
        self._u_prev: np.ndarray | None = None
        self._delay = spec.delay_ms / 1e3 / dt  # in model steps
        self.events: list[tuple[str, str, str]] = []

    def state(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        self._x[: len(q)] = q
        self._x[len(q):] = momentum(self.pr, q, dq) if self.momentum else dq
        return self._x

    def step(self, q, dq, q_ref=None, dq_ref=None, ddq_ref=None, k: int = 0) -> np.ndarray:
        x = self.state(q, dq)
        n = len(x)
        if not np.all(np.isfinite(x)):
            # a broken measurement must not poison the observer's memory: hold the plan, skip the update
            u = self.mpc.fallback()[0]
            self.events.append(("state_nonfinite", "warn", f"step {k}: non-finite state; previous plan shifted"))
            self.info = StepInfo(self.geso.d_hat.copy() if self.geso is not None else np.zeros(0),
                                 np.full(n, np.nan), 0.0, "non-finite data")
            return u
        z = self.model.lift(x)
        if self.geso is not None:
            d_hat = self.geso.correct(x)
            self._e[:n] = d_hat * self.dt  # pinv(C) = [I; 0] for C = [I, 0]
        z_plan = z
        if self._delay > 0 and self._u_prev is not None:
            # the command takes effect delay_ms after the state was sampled; until then the old one acts:
            # start the plan from the state then, a fraction of one model step along z+ = A z + B u + e
            z_plan = z + self._delay * (self.model.A @ z + self.model.B @ self._u_prev + self._e - z)
        res = self.mpc.solve(z_plan, self._e, self._pad[k + 1:k + 1 + self.S], self._u_prev)
        self.mpc_last = res
        u = res.plan[0]
        self._u_prev = u
        if not res.ok:
            self.events.append(("solver_fallback", "warn",
                                f"step {k}: PIQP {res.status}; applied the previous plan shifted by one step, clamped"))
        x_next = self._A_x @ z + self._B_x @ u  # C (A z + B u), with C = [I, 0]
        if self.geso is not None:
            self.geso.predict(x, x_next)
            x_next = x_next + self._e[:n]
        self.info = StepInfo(self.geso.d_hat.copy() if self.geso is not None else np.zeros(0), x_next,
                             res.solve_time_s, res.status)
        return u
