"""The baseline controller: computed torque on the rigid-body model.

tau = M(q) (ddq_ref + kd (dq_ref - dq) + kp (q_ref - q)) + C(q, dq) dq + g(q)

With an exact model the joint error obeys e'' + kd e' + kp e = 0; the
disturbances of the scenarios are what it does not know about.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from controller.base import Controller
from harness.contract.controllers import ControllerConfig, register_controller
from harness.model.dynamics import PinRobot, mass_matrix, nonlinear_effects, pin_robot


class ComputedTorqueConfig(ControllerConfig):
    """Computed torque with pinocchio: tau = M(q)(ddq_ref + Kd e_dot + Kp e) + C dq + g."""

    kind: Literal["computed_torque"] = "computed_torque"
    kp: float = Field(400.0, gt=0, description="position gain, 1/s^2")
    kd: float = Field(40.0, gt=0, description="velocity gain, 1/s")


@register_controller(ComputedTorqueConfig)
class ComputedTorqueController(Controller):
    @classmethod
    def from_config(cls, config: ComputedTorqueConfig, robot, *, dt: float, seed: int, ref=None) -> "ComputedTorqueController":
        return cls(config, pin_robot(robot))

    def __init__(self, spec: ComputedTorqueConfig, pr: PinRobot) -> None:
        self.kp = spec.kp
        self.kd = spec.kd
        self.pr = pr
        self._acc = np.zeros(pr.robot.nq)

    def step(self, q: np.ndarray, dq: np.ndarray, q_ref: np.ndarray, dq_ref: np.ndarray, ddq_ref: np.ndarray,
             k: int = 0) -> np.ndarray:
        acc = self._acc
        np.subtract(q_ref, q, out=acc)
        acc *= self.kp
        acc += self.kd * (dq_ref - dq)
        acc += ddq_ref
        return mass_matrix(self.pr, q) @ acc + nonlinear_effects(self.pr, q, dq)
