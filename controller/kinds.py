"""Controller kinds by the scenario's ``controller.kind``: one small factory each."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from harness.dynamics import pin_robot
from harness.robots import Robot
from harness.scenario import ComputedTorque, Excitation, ZeroTorque


class Controller(Protocol):
    def step(self, q: np.ndarray, dq: np.ndarray, q_ref: np.ndarray, dq_ref: np.ndarray, ddq_ref: np.ndarray) -> np.ndarray:
        """Full joint torque (gravity included) for the measured state and the reference."""


def make_controller(spec, robot: Robot, dt: float = 0.01, seed: int = 0) -> Controller:
    """``dt`` (control period, s) and ``seed`` matter to controllers with time or randomness of their own."""
    if isinstance(spec, ComputedTorque):
        from controller.computed_torque import ComputedTorqueController

        return ComputedTorqueController(spec, pin_robot(robot))
    if isinstance(spec, Excitation):
        from controller.excitation import ExcitationController

        return ExcitationController(spec, pin_robot(robot), dt, seed)
    if isinstance(spec, ZeroTorque):
        from controller.excitation import ZeroTorqueController

        return ZeroTorqueController(robot.nq)
    raise ValueError(f"controller kind {spec.kind!r} has no implementation")
