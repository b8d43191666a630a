"""The controller: what the controller process steps, a built-in kind's or a plug-in's. ``step`` is required,
the rest has defaults.

What the process uses of it, state after state (``controller.process.respond``):

- ``step(q, dq, q_ref, dq_ref, ddq_ref, k) -> tau``: full joint torque, gravity included, for the measured state
  and the reference of step ``k``;
- ``info`` after the step: a ``StepInfo`` for the estimate channel, or None (nothing to publish);
- ``events``: (kind, severity, detail) the process publishes and clears;
- ``latency_aware``: True for a controller that plans for the loop's latency; the process then sets its
  ``plan_delay_s`` to the latency measured (``controller.blocks.latency``) before each step.

A plug-in package makes its own:

    class Params(BaseModel):                 # its options; a scenario's controller.params, validated here
        kp: float = 100.0

    class JointPd(Controller):
        Params = Params
        def __init__(self, params, robot, *, dt, seed, ref): super().__init__(params, robot, dt=dt, seed=seed, ref=ref)
        def step(self, q, dq, q_ref, dq_ref, ddq_ref, k=0): return tau

and either names it in a scenario (``controller: {kind: python, entry: "pkg.module:JointPd", params: {...}}``,
built by ``from_params``) or registers a kind of its own (a ``ControllerConfig`` with a ``kind`` literal,
``@register_controller`` on a class whose ``from_config(config, robot, *, dt, seed, ref)`` returns the
controller, and a ``hil.controllers`` entry point in its pyproject), as the built-in kinds do: their
controllers are subclasses with constructors of their own, built by their ``from_config``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict

if TYPE_CHECKING:
    from harness.contract.reference import JointReference
    from harness.model.robots import Robot


class NoParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


@dataclass
class StepInfo:
    """A step's internals, published on the estimate channel."""

    disturbance: np.ndarray  # d_hat, in x coordinates per second (for a momentum model's p rows: Nm)
    predicted_state: np.ndarray  # x_{k+1} as the controller's model predicts it
    solve_time_s: float
    solver_status: str


class Controller:
    Params: ClassVar[type[BaseModel]] = NoParams
    info: StepInfo | None = None
    latency_aware: bool = False
    plan_delay_s: float = 0.0  # the state->torque latency the step plans for, s
    _events: list[tuple[str, str, str]] | None = None

    def __init__(self, params: BaseModel, robot: Robot, *, dt: float, seed: int, ref: JointReference | None) -> None:
        self.params, self.robot, self.dt, self.seed, self.ref = params, robot, dt, seed, ref

    @classmethod
    def from_params(cls, params: dict | BaseModel, robot: Robot, *, dt: float, seed: int,
                    ref: JointReference | None) -> "Controller":
        """A plug-in built from a scenario's ``params`` (validated by its ``Params``)."""
        p = params if isinstance(params, cls.Params) else cls.Params.model_validate(params)
        return cls(p, robot, dt=dt, seed=seed, ref=ref)

    @property
    def events(self) -> list[tuple[str, str, str]]:
        """(kind, severity, detail) to publish; made on first use, so a subclass's own constructor need not."""
        if self._events is None:
            self._events = []
        return self._events

    @events.setter
    def events(self, value: list[tuple[str, str, str]]) -> None:
        self._events = value  # a controller made of another shares its list (ral)

    def reset(self) -> None:
        """Forget the past (a new run with the same object); nothing to forget by default."""

    def step(self, q: np.ndarray, dq: np.ndarray, q_ref: np.ndarray, dq_ref: np.ndarray, ddq_ref: np.ndarray,
             k: int = 0) -> np.ndarray:
        """Full joint torque (gravity included) for the measured state and the reference of step ``k``."""
        raise NotImplementedError(f"{type(self).__name__} has no step()")
