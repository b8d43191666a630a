"""The base class of a controller kind, built-in or a plug-in: ``step`` is required, the rest has defaults.

A kind is a class and the pydantic model of its options. A plug-in package makes its own:

    class Params(BaseModel):                 # its options; a scenario's controller.params, validated here
        kp: float = 100.0

    class JointPd(Controller):
        Params = Params
        def __init__(self, params, robot, *, dt, seed, ref): ...
        def step(self, q, dq, q_ref, dq_ref, ddq_ref, k=0): return tau

and either names it in a scenario (``controller: {kind: python, entry: "pkg.module:JointPd", params: {...}}``)
or registers a kind of its own (a ``ControllerConfig`` with a ``kind`` literal, ``@register_controller``,
and a ``hil.controllers`` entry point in its pyproject), as the built-in kinds do.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict


class NoParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Controller:
    Params: ClassVar[type[BaseModel]] = NoParams
    info = None  # after a step: a StepInfo for the estimate channel (disturbance, predicted state, solve time)

    def __init__(self, params: BaseModel, robot, *, dt: float, seed: int, ref) -> None:
        self.params, self.robot, self.dt, self.seed, self.ref = params, robot, dt, seed, ref
        self.events: list[tuple[str, str, str]] = []  # (kind, severity, detail): published and cleared by the process

    @classmethod
    def from_params(cls, params: dict | BaseModel, robot, *, dt: float, seed: int, ref) -> "Controller":
        p = params if isinstance(params, cls.Params) else cls.Params.model_validate(params)
        return cls(p, robot, dt=dt, seed=seed, ref=ref)

    def reset(self) -> None:
        """Forget the past (a new run with the same object); nothing to forget by default."""

    def step(self, q: np.ndarray, dq: np.ndarray, q_ref: np.ndarray, dq_ref: np.ndarray, ddq_ref: np.ndarray,
             k: int = 0) -> np.ndarray:
        """Full joint torque (gravity included) for the measured state and the reference of step ``k``."""
        raise NotImplementedError(f"{type(self).__name__} has no step()")
