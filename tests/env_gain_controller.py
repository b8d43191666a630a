"""Computed torque whose every command is scaled by ``$HIL_TEST_SCALE`` (default 1), read when the controller
starts: something outside the scenario file and the baseline that changes a run's verdict, as a machine's timing
does a realtime run's. A scenario names it with ``{kind: python, entry: "env_gain_controller:EnvScaled"}`` (the
tests put this folder on the PYTHONPATH)."""

from __future__ import annotations

import os

import numpy as np

from controller.base import Controller
from controller.computed_torque import ComputedTorqueConfig, ComputedTorqueController
from harness.model.dynamics import pin_robot


class EnvScaled(Controller):
    def __init__(self, params, robot, *, dt: float, seed: int, ref) -> None:
        super().__init__(params, robot, dt=dt, seed=seed, ref=ref)
        self.inner = ComputedTorqueController(ComputedTorqueConfig(), pin_robot(robot))
        self.scale = float(os.environ.get("HIL_TEST_SCALE", "1"))

    def step(self, q, dq, q_ref, dq_ref, ddq_ref, k: int = 0) -> np.ndarray:
        return self.scale * self.inner.step(q, dq, q_ref, dq_ref, ddq_ref, k)
