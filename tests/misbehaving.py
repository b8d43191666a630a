"""A controller that tracks with computed torque and misbehaves in a window of plant time, as a buggy
controller would: a scenario names it with ``{kind: python, entry: "misbehaving:Misbehaving", params: ...}``
(the tests put this folder on the controller process's PYTHONPATH)."""

from __future__ import annotations

import time
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict

from controller.base import Controller
from controller.computed_torque import ComputedTorqueConfig, ComputedTorqueController
from harness.model.dynamics import pin_robot


class Params(BaseModel):
    model_config = ConfigDict(extra="forbid")
    mode: Literal["nan", "short", "hang"] = "nan"  # NaN torques, one value too few, or a step that never returns
    from_s: float = 0.0  # plant time the misbehaviour starts at
    until_s: float = 1e9  # ... and ends at


class Misbehaving(Controller):
    Params = Params

    def __init__(self, params: Params, robot, *, dt: float, seed: int, ref) -> None:
        super().__init__(params, robot, dt=dt, seed=seed, ref=ref)
        self.inner = ComputedTorqueController(ComputedTorqueConfig(), pin_robot(robot))

    def step(self, q, dq, q_ref, dq_ref, ddq_ref, k=0):
        tau = self.inner.step(q, dq, q_ref, dq_ref, ddq_ref, k)
        p = self.params
        if not p.from_s <= k * self.dt < p.until_s:
            return tau
        if p.mode == "hang":
            time.sleep(3600)
        if p.mode == "short":
            return tau[:-1]
        return np.full_like(tau, np.nan)
