"""RAL, the paper's baseline after Lyu et al. 2025: an actively learned Koopman model under the same linear
MPC, and a higher-order nonlinear ESO whose compensation is added to the MPC's output behind a saturation
filter (the paper: "they must be appended to the MPC output, necessitating external saturation filters").

Each step, with x = [q, dq] (the model is an explicit-state one: NLK's kind, trained on actively chosen
data by ``hil active``):

    u_mpc = the koopman_mpc controller's plan[0] with its own observer off (it plans on the nominal model)
    f_hat = the ESO's lumped acceleration (controller/blocks/neso.py), from q_k
    u_c   = -G(q) f_hat,  G = M(q) ("inertia", default) or (B_dq / dt)^+ ("model")
    u     = the saturation filter (controller/blocks/saturation.py) of u_mpc + u_c: torque limits and a rate limit
    then the ESO takes the known velocity increment for the torque actually applied:
        dv = the model's drift (C A z)_dq - dq  +  dt G^-1 u
    (G^-1 = M(q)^-1 or B_dq / dt: the input channel whose inverse the compensation is)

So the MPC never sees the compensation (the observer is "placed outside the control loop"), and the
observer sees exactly what went out, clipped or not, so a saturated command does not wind it up.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from controller.base import Controller, StepInfo
from controller.blocks.neso import NonlinearEso
from controller.blocks.saturation import SaturationFilter
from controller.koopman.model import ModelFileError, load_model
from controller.koopman_mpc import KoopmanMpcConfig, KoopmanMpcController, KoopmanMpcSettings
from harness.contract.controllers import register_controller
from harness.contract.reference import JointReference
from harness.model.dynamics import PinRobot, mass_matrix, pin_robot

# The rate limit of an arm that states none (the serial arms): the FR3's 1000 Nm/s, which at 100 Hz lets a
# command move 10 Nm (a fifth of the 3R's 50 Nm) per step.
DEFAULT_TAU_RATE = 1000.0


class RalConfig(KoopmanMpcSettings):
    """koopman_mpc's MPC (observer off) on an explicit-state model, plus a nonlinear ESO's compensation added
    to its output through a saturation filter. MPC fields as koopman_mpc's."""

    kind: Literal["ral"] = "ral"
    compensation: bool = Field(True, description="add the ESO's compensation to the MPC output (off: the MPC alone)")
    omega: float = Field(30.0, gt=0, description="ESO bandwidth, rad/s: its linearisation has every pole at -omega")
    extended: int = Field(2, ge=1, le=4, description="extended states per joint: 1 estimates f, 2 also f' (order 4)")
    delta: float = Field(0.01, gt=0, description="fal's linear zone, rad: |e| beyond it gets the |e|^a gain")
    gain: Literal["inertia", "model"] = Field(
        "inertia", description="torque per unit of estimated acceleration: M(q) of the arm's rigid-body model "
        "(inertia) or the Koopman model's own input gain, (B's dq rows / dt)^+ (model)")
    tau_rate_max: float | Literal["robot"] = Field(
        "robot", description="the filter's rate limit, Nm/s; robot: the arm's own, or 1000 where it states none")

    def preflight(self, robot, dt: float) -> None:
        model = load_model(self.model, robot=robot.arm, dt=dt)  # ModelFileError names the file and the mismatch
        if model.state != "explicit" or model.bilinear:
            raise ModelFileError(f"{self.model}: RAL needs an explicit-state linear (nlk) model, "
                                 f"this one is {model.kind}")


def _mpc_config(spec: RalConfig) -> KoopmanMpcConfig:
    """The base MPC's own config: RAL's MPC fields, the linear GESO off."""
    fields = {k: getattr(spec, k) for k in KoopmanMpcSettings.model_fields if k != "kind"}
    return KoopmanMpcConfig(**fields, observer=False)


@register_controller(RalConfig)
class RalController(Controller):
    @classmethod
    def from_config(cls, config: RalConfig, robot, *, dt: float, seed: int,
                    ref: JointReference | None = None) -> "RalController":
        if ref is None:
            raise ValueError("ral looks ahead along the reference: it needs ref")
        return cls(config, pin_robot(robot), ref, dt)

    def __init__(self, spec: RalConfig, pr: PinRobot, ref: JointReference, dt: float, model=None) -> None:
        self.base = KoopmanMpcController(_mpc_config(spec), pr, ref, dt, model=model)
        if self.base.momentum:
            raise ValueError(f"{spec.model}: RAL's observer works on [q, dq]; it needs an nlk model")
        self.spec, self.pr, self.dt = spec, pr, dt
        robot = pr.robot
        nq = robot.nq
        self.nq = nq
        rate = spec.tau_rate_max
        if rate == "robot":
            rate = robot.tau_rate_max if robot.tau_rate_max is not None else DEFAULT_TAU_RATE
        self.filter = SaturationFilter(robot.tau_max, float(rate), dt)
        self.eso = NonlinearEso(nq, spec.omega, dt, extended=spec.extended, delta=spec.delta) if spec.compensation else None
        B_dq = (self.base.model.C @ self.base.model.B)[nq:]  # the model's velocity increment per Nm over one step
        self._B_dq = np.ascontiguousarray(B_dq)
        self._G_model = np.linalg.pinv(B_dq / dt)
        self._zero = np.zeros(nq)
        self._d = np.zeros(2 * nq)  # the estimate on the wire: [0 (q rows), G(q) f_hat (Nm)]
        self.info: StepInfo | None = None
        self.events = self.base.events  # the process drains this list: one list for both layers

    # the controller process hands the measured latency to a latency-aware controller: the base MPC plans for it
    @property
    def latency_aware(self) -> bool:
        return self.base.latency_aware

    @property
    def plan_delay_s(self) -> float:
        return self.base.plan_delay_s

    @plan_delay_s.setter
    def plan_delay_s(self, value: float) -> None:
        self.base.plan_delay_s = value

    @property
    def mpc_last(self):
        return self.base.mpc_last

    def step(self, q, dq, q_ref=None, dq_ref=None, ddq_ref=None, k: int = 0) -> np.ndarray:
        u_mpc = self.base.step(q, dq, q_ref, dq_ref, ddq_ref, k)
        base = self.base.info
        x_next = base.predicted_state
        finite = bool(np.all(np.isfinite(x_next)))
        if self.eso is None or not finite:
            # no observer, or a broken measurement (the base held its plan): nothing to update, the filter still acts
            u = self.filter.apply(u_mpc)
            self.info = StepInfo(self._d.copy(), x_next, base.solve_time_s, base.solver_status)
            return u
        f_hat = self.eso.correct(q, dq)
        M = mass_matrix(self.pr, q) if self.spec.gain == "inertia" else None
        u_c = -(M @ f_hat) if M is not None else -(self._G_model @ f_hat)
        u = self.filter.apply(u_mpc + u_c)
        # the known velocity increment: the model's own drift (its prediction for u_mpc, which the base computed,
        # less u_mpc's share through the model's B) plus the torque actually applied through the input channel
        # G^-1 the compensation inverts. One channel for both, so the observer's f is what that channel does not
        # explain, and -G f_hat cancels exactly that
        drift = x_next[self.nq:] - dq - self._B_dq @ u_mpc
        dv_u = self.dt * np.linalg.solve(M, u) if M is not None else self._B_dq @ u
        dv = drift + dv_u
        dv_extra = dv_u - self._B_dq @ u_mpc  # the prediction's change from u_mpc to u
        # on the wire: the lumped disturbance as the torque that cancels it, Nm (-u_c, the estimate this step
        # used): a constant joint torque then reads as a constant, as the momentum GESO's p rows do
        np.negative(u_c, out=self._d[self.nq:])
        self.eso.predict(dv)
        x_pred = x_next.copy()
        x_pred[self.nq:] += dv_extra
        self.info = StepInfo(self._d.copy(), x_pred, base.solve_time_s, base.solver_status)
        return u
