"""Building the controller a scenario names: its registered class (harness.contract.controllers) from its config.

Every controller class has ``from_config(config, robot, *, dt, seed, ref)``: ``dt`` (control period, s) and
``seed`` matter to controllers with time or randomness of their own, ``ref`` (the whole reference) to those
that look ahead. A built controller has ``step(q, dq, q_ref, dq_ref, ddq_ref, k) -> tau`` (full joint torque,
gravity included) and may have ``info`` (a StepInfo for the estimate channel after each step) and
``events`` (a list of (kind, severity, detail) the process publishes and clears).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from harness.contract.controllers import ControllerConfig, registration
from harness.contract.reference import JointReference
from harness.model.robots import Robot


class Controller(Protocol):
    def step(self, q: np.ndarray, dq: np.ndarray, q_ref: np.ndarray, dq_ref: np.ndarray, ddq_ref: np.ndarray,
             k: int = 0) -> np.ndarray:
        """Full joint torque (gravity included) for the measured state and the reference of step k."""


def make_controller(config: ControllerConfig, robot: Robot, dt: float = 0.01, seed: int = 0,
                    ref: JointReference | None = None) -> Controller:
    cls = registration(config.kind).implementation
    return cls.from_config(config, robot, dt=dt, seed=seed, ref=ref)
