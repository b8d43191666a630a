"""``controller.kind: python``: a controller class from any installed package, named by its entry.

The harness validates ``params`` with the class's own ``Params`` model when it loads the scenario
(harness.contract.controllers.PythonController); here the class is built in the controller process.
"""

from __future__ import annotations

from controller.base import Controller
from harness.contract.controllers import PythonController, load_entry, register_controller


@register_controller(PythonController)
class PythonPlugin:
    @classmethod
    def from_config(cls, config: PythonController, robot, *, dt: float, seed: int, ref=None) -> Controller:
        impl = load_entry(config.entry)
        if not (isinstance(impl, type) and issubclass(impl, Controller)):
            raise TypeError(f"entry {config.entry!r}: {impl.__name__} is not a controller.base.Controller subclass")
        return impl.from_params(config.params, robot, dt=dt, seed=seed, ref=ref)
