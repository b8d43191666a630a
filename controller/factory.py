"""Building the controller a scenario names: its registered class (harness.contract.controllers) from its config.

Every registered class has ``from_config(config, robot, *, dt, seed, ref)``: ``dt`` (control period, s) and
``seed`` matter to controllers with time or randomness of their own, ``ref`` (the whole reference) to those
that look ahead. What it returns is a ``controller.base.Controller``.
"""

from __future__ import annotations

from controller.base import Controller
from harness.contract.controllers import ControllerConfig, registration
from harness.contract.reference import JointReference
from harness.model.robots import Robot


def make_controller(config: ControllerConfig, robot: Robot, dt: float = 0.01, seed: int = 0,
                    ref: JointReference | None = None) -> Controller:
    impl = registration(config.kind).implementation
    ctrl = impl.from_config(config, robot, dt=dt, seed=seed, ref=ref)
    if not isinstance(ctrl, Controller):
        raise TypeError(f"controller kind {config.kind!r}: {impl.__module__}.{impl.__qualname__}.from_config made a "
                        f"{type(ctrl).__name__}, not a controller.base.Controller")
    return ctrl
