"""KGP, the paper's Koopman + Gaussian-process baseline (after Lu et al. 2024), as a controller kind.

The same linear MPC as koopman_mpc (PIQP, same cost, bounds and blocking) on an explicit-state linear
Koopman model (the NLK model), no observer, with the posterior mean of a sparse GP of that model's
one-step residual inside the prediction (controller.koopman.gp):

    z_{j+1} = A z_j + B u_j + pinv(C) mu(x_j),   j = 0..S-1     (mu(x_j, u_j) for a GP on [x, u])

The MPC stays a QP: mu is evaluated before the solve along the previous plan (its predicted states and
inputs, shifted by one step; the measured state for j = 0), the usual way a GP mean enters a linear
MPC, and enters as a known per-step term (LinearMpc offsets). Online (``window`` > 0, the default, as
in Lu et al., who update the GP online) each new state gives the residual of the last step's nominal
prediction, and the GP is conditioned on the last ``window`` of them as well (gp.WindowGp): that is how
it can follow a disturbance it never saw in training. docs/baselines.md has the
assumptions and the figures.
"""

from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from controller.koopman.gp import SparseGp, WindowGp, load_gp
from controller.koopman.model import KoopmanModel, ModelFileError, load_model
from controller.koopman_mpc import KoopmanMpcConfig, KoopmanMpcController
from harness.contract.controllers import register_controller
from harness.contract.reference import JointReference
from harness.model.dynamics import PinRobot


class KgpConfig(KoopmanMpcConfig):
    """Linear MPC (PIQP) on an NLK model plus a sparse GP of its one-step residual (a KGP model file from
    ``hil train --model kgp``). The MPC's options are koopman_mpc's; KGP has no observer (k1/k2 unused)."""

    kind: Literal["kgp"] = "kgp"
    file_fields: ClassVar[tuple[str, ...]] = ("model",)
    observer: Literal[False] = Field(False, description="KGP has no disturbance observer; the GP is its correction")
    window: int = Field(20, ge=0, le=200, description="online: condition the GP on the last this many measured "
                        "residuals too (0: the offline GP only)")
    window_noise: float = Field(1.0, gt=0, description="online: the window's observation noise over the offline "
                                "GP's (larger: a smoother, slower correction)")
    gp_along: Literal["plan", "current"] = Field("plan", description="evaluate the GP mean along the previous plan "
                                                 "(plan), or once at the current state, held over the horizon")

    def preflight(self, robot, dt: float) -> None:
        model = load_model(self.model, robot=robot.arm, dt=dt)
        _check_kgp(model, self.model)
        load_gp(self.model, model.n, model.m)


def _check_kgp(model: KoopmanModel, path) -> None:
    if model.state != "explicit" or model.bilinear:
        raise ModelFileError(f"{path}: KGP needs an explicit-state linear Koopman model (nlk), this one is {model.kind!r}")


@register_controller(KgpConfig)
class KgpController(KoopmanMpcController):
    OFFSETS = True

    def __init__(self, spec: KgpConfig, pr: PinRobot, ref: JointReference, dt: float,
                 model: KoopmanModel | None = None, gp: SparseGp | None = None) -> None:
        model = model or load_model(spec.model, robot=pr.robot.arm, dt=dt)
        _check_kgp(model, spec.model)
        self.gp = gp or load_gp(spec.model, model.n, model.m)
        super().__init__(spec, pr, ref, dt, model=model)
        n, m, S = model.n, model.m, self.S
        self.online = WindowGp(self.gp, spec.window, spec.window_noise) if spec.window > 0 else None
        d = self.gp.d  # GP inputs: x_j (d = n) or [x_j, u_j] (d = n + m)
        self._with_u = d == n + m
        self._inp = np.zeros((S, d))  # along the horizon, reused every step
        self._inp_now = np.zeros(d)
        self._last_inp = np.zeros(d)
        self._last_nominal = np.zeros(n)
        self._have_last = False
        self.last_offsets: np.ndarray | None = None  # the mu_j of the last solve (tests, inspection)

    def step(self, q, dq, q_ref=None, dq_ref=None, ddq_ref=None, k: int = 0) -> np.ndarray:
        u = super().step(q, dq, q_ref, dq_ref, ddq_ref, k)
        if self.info.solver_status == "non-finite data":
            self._have_last = False  # no nominal prediction was made this step: the next residual is not one step's
        return u

    def gp_mean(self, inp: np.ndarray) -> np.ndarray:
        return self.online.mean(inp) if self.online is not None else self.gp.mean(inp)

    def _plan_offsets(self, x: np.ndarray, k: int) -> np.ndarray:
        if self.online is not None and self._have_last:
            # what the last step's nominal prediction missed: the GP's training target, measured now
            self.online.update(self._last_inp, x - self._last_nominal)
        n = len(x)
        inp = self._inp
        prev_x = self.mpc.predicted_outputs() if self.spec.gp_along == "plan" else None
        prev_u = self.mpc._prev  # the plan in force (solved or fallback), None before the first step
        inp[:, :n] = x
        if prev_x is not None:
            inp[1:, :n] = prev_x[1:]  # the last plan's x at k+1..k+S-1 (its X_2..X_S)
        if not self._with_u:
            pass
        elif prev_u is None:
            inp[:, n:] = 0.0
        elif self.spec.gp_along == "plan":
            inp[:-1, n:] = prev_u[1:]
            inp[-1, n:] = prev_u[-1]
        else:
            inp[:, n:] = prev_u[min(1, len(prev_u) - 1)]
        self.last_offsets = self.gp_mean(inp)
        return self.last_offsets

    def _predict_next(self, x: np.ndarray, z: np.ndarray, u: np.ndarray) -> np.ndarray:
        nominal = self._A_x @ z + self._B_x @ u
        n = len(x)
        self._inp_now[:n] = x
        if self._with_u:
            self._inp_now[n:] = u
        self._last_inp[:] = self._inp_now
        self._last_nominal[:] = nominal
        self._have_last = True
        return nominal + self.gp_mean(self._inp_now)  # x_{k+1} = C (A z + B u) + mu(x, u)
