"""A controller from outside the harness: joint-space PD plus gravity, tau = g(q) + kp (q_ref - q) + kd (dq_ref - dq).

Two ways into a scenario, with no edit to the harness:

    controller: {kind: python, entry: "hil_example_pd:JointPd", params: {kp: 50, kd: 3}}
    controller: {kind: joint_pd, kp: 50, kd: 3}              # the kind this package registers
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from controller.base import Controller
from harness.contract.controllers import ControllerConfig, register_controller
from harness.model.dynamics import gravity, pin_robot


class Params(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
    # gains for the light serial arms at 100 Hz; a heavy arm wants more (the FR3: hundreds of Nm/rad)
    kp: float = Field(50.0, gt=0, description="stiffness per joint, Nm/rad")
    kd: float = Field(3.0, gt=0, description="damping per joint, Nm s/rad")


class JointPd(Controller):
    Params = Params

    def __init__(self, params: Params, robot, *, dt: float, seed: int, ref) -> None:
        super().__init__(params, robot, dt=dt, seed=seed, ref=ref)
        self.pr = pin_robot(robot)

    def step(self, q, dq, q_ref, dq_ref, ddq_ref, k: int = 0) -> np.ndarray:
        return gravity(self.pr, q) + self.params.kp * (q_ref - q) + self.params.kd * (dq_ref - dq)


class JointPdConfig(ControllerConfig):
    kind: Literal["joint_pd"] = "joint_pd"
    kp: float = Field(50.0, gt=0)
    kd: float = Field(3.0, gt=0)


@register_controller(JointPdConfig)
class JointPdKind:
    @classmethod
    def from_config(cls, config: JointPdConfig, robot, *, dt: float, seed: int, ref=None) -> JointPd:
        return JointPd.from_params({"kp": config.kp, "kd": config.kd}, robot, dt=dt, seed=seed, ref=ref)
