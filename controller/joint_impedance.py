"""Joint impedance: a spring and a damper per joint in N m/rad and N m s/rad, plus gravity.

tau = g(q) + K (q_ref - q) + D (dq_ref - dq)

Unlike computed torque, nothing is scaled by the model's M(q): the torque a joint gets for an error does not
depend on the inertia the model believes, so it moves an arm whose drives (rotor inertia, damping, friction)
the model does not know yet. That is what a calibration run needs (scenarios/calibrate_fr3.yaml): every
joint driven through its motion whatever its unknown inertia. The FR3 values in that file are libfranka's
joint impedance example's.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from controller.base import Controller
from harness.contract.controllers import ControllerConfig, register_controller
from harness.contract.errors import ConfigError
from harness.model.dynamics import PinRobot, gravity, mass_matrix, pin_robot

# the defaults: per joint a spring whose natural frequency on the model's inertia at home is a fraction of the
# control rate (a zero-order hold at the control rate stays well stable), damped at DAMPING_RATIO, and never
# stiffer than STIFFNESS_PER_NM x the torque limit (the FR3's 87 N m: ~600 N m/rad, libfranka's example's)
OMEGA_DT = 0.3  # natural frequency x control period
DAMPING_RATIO = 0.7
STIFFNESS_PER_NM = 7.0


class JointImpedanceConfig(ControllerConfig):
    """tau = g(q) + K (q_ref - q) + D (dq_ref - dq), per joint; default K from the torque limits."""

    kind: Literal["joint_impedance"] = "joint_impedance"
    stiffness: list[float] | None = Field(None, description="N m/rad per joint; default: a natural frequency of "
                                          f"{OMEGA_DT:g} / control period on the model's inertia at home, at most "
                                          f"{STIFFNESS_PER_NM:g} x the joint's torque limit")
    damping: list[float] | None = Field(None, description=f"N m s/rad per joint; default: damping ratio {DAMPING_RATIO:g}")

    def preflight(self, robot, dt: float) -> None:
        for name in ("stiffness", "damping"):
            v = getattr(self, name)
            if v is not None and (len(v) != robot.nq or any(x < 0 for x in v)):
                raise ConfigError(f"controller.{name}: {len(v)} values, need {robot.nq} (one per joint), each >= 0")


@register_controller(JointImpedanceConfig)
class JointImpedanceController(Controller):
    @classmethod
    def from_config(cls, config: JointImpedanceConfig, robot, *, dt: float, seed: int,
                    ref=None) -> "JointImpedanceController":
        pr = pin_robot(robot)
        inertia = np.diag(mass_matrix(pr, np.asarray(robot.q_home)))
        k_auto = np.minimum((OMEGA_DT / dt) ** 2 * inertia, STIFFNESS_PER_NM * np.asarray(robot.tau_max))
        k = np.asarray(config.stiffness if config.stiffness is not None else k_auto, float)
        d = np.asarray(config.damping if config.damping is not None else 2 * DAMPING_RATIO * np.sqrt(k * inertia), float)
        return cls(pr, k, d)

    def __init__(self, pr: PinRobot, stiffness: np.ndarray, damping: np.ndarray) -> None:
        self.pr, self.k, self.d = pr, stiffness, damping

    def step(self, q: np.ndarray, dq: np.ndarray, q_ref: np.ndarray, dq_ref: np.ndarray, ddq_ref: np.ndarray,
             k: int = 0) -> np.ndarray:
        return gravity(self.pr, q) + self.k * (q_ref - q) + self.d * (dq_ref - dq)
