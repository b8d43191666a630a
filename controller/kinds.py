"""Controller kinds by the scenario's ``controller.kind``: one small factory each."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from harness.dynamics import pin_robot
from harness.robots import Robot
from harness.paths import JointReference
from harness.scenario import ComputedTorque, Excitation, KoopmanMpc, ZeroTorque


class Controller(Protocol):
    """Optional attributes a controller may have: ``info`` (a StepInfo for the estimate channel after each
    step) and ``events`` (a list of (kind, severity, detail) the process publishes and clears)."""

    def step(self, q: np.ndarray, dq: np.ndarray, q_ref: np.ndarray, dq_ref: np.ndarray, ddq_ref: np.ndarray,
             k: int = 0) -> np.ndarray:
        """Full joint torque (gravity included) for the measured state and the reference of step k."""


def make_controller(spec, robot: Robot, dt: float = 0.01, seed: int = 0, ref: JointReference | None = None) -> Controller:
    """``dt`` (control period, s) and ``seed`` matter to controllers with time or randomness of their own;
    ``ref`` (the whole reference) to those that look ahead."""
    if isinstance(spec, ComputedTorque):
        from controller.computed_torque import ComputedTorqueController

        return ComputedTorqueController(spec, pin_robot(robot))
    if isinstance(spec, Excitation):
        from controller.excitation import ExcitationController

        return ExcitationController(spec, pin_robot(robot), dt, seed)
    if isinstance(spec, ZeroTorque):
        from controller.excitation import ZeroTorqueController

        return ZeroTorqueController(robot.nq)
    if isinstance(spec, KoopmanMpc):
        from controller.koopman_mpc import KoopmanMpcController

        if ref is None:
            raise ValueError("koopman_mpc looks ahead along the reference: make_controller needs ref")
        return KoopmanMpcController(spec, pin_robot(robot), ref, dt)
    raise ValueError(f"controller kind {spec.kind!r} has no implementation")
