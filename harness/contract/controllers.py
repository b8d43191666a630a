"""The controller registry: which ``controller.kind`` a scenario may name, and what its options are.

A controller kind is a pair registered together: a pydantic config (the scenario's ``controller:``
mapping, with a ``kind`` literal) and the class the controller process builds from it. The
controller's own module registers both with a decorator, the way dm_control's suite registers its
tasks::

    class ComputedTorqueConfig(ControllerConfig):
        kind: Literal["computed_torque"] = "computed_torque"
        kp: float = 400.0

    @register_controller(ComputedTorqueConfig)
    class ComputedTorqueController: ...

The harness never imports a controller module. It finds them through the ``hil.controllers`` entry
point group (name = kind, value = the module or ``module:Class`` to import; importing it registers),
so a kind installed by another package is found the same way as a built-in one. The scenario schema's
``controller`` field is validated against whatever is registered at validation time.

A process that does not run the controller (the plant, the bridge) may validate a scenario without
resolving the kind (``resolve=False`` in harness.contract.scenario): it then holds an
``UnresolvedController`` that keeps the fields as given.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, ClassVar, Literal

from pydantic import ConfigDict, Field, ValidationInfo, field_validator

from harness.contract.strict import MAX_WAIT_S, Strict

ENTRY_POINT_GROUP = "hil.controllers"


class ControllerConfig(Strict):
    """Base of every controller's options. ``file_fields``: fields that name files; a relative path is
    relative to the scenario file that names it, and the run attaches each such file to its log."""

    kind: str
    file_fields: ClassVar[tuple[str, ...]] = ()

    def preflight(self, robot, dt: float) -> None:
        """Checks that need more than the schema, run before any process starts (a model file trained for
        another robot or rate, say); raise a HilError saying what is wrong. ``robot`` is the run's arm
        (name, nq, limits), ``dt`` its control period in seconds."""


class UnresolvedController(ControllerConfig):
    """A controller section validated only for its ``kind`` (a process that will not build it)."""

    model_config = ConfigDict(extra="allow", frozen=True)


@dataclass(frozen=True)
class Registration:
    kind: str
    config: type[ControllerConfig]
    implementation: type


_REGISTRY: dict[str, Registration] = {}
_discovered = False
_BROKEN: dict[str, str] = {}  # kind -> why its entry point's module does not import


def register_controller(config: type[ControllerConfig]) -> Callable[[type], type]:
    """Class decorator: ``config``'s ``kind`` literal names the kind, the decorated class implements it."""
    kind = config.model_fields["kind"].default
    if not isinstance(kind, str) or not kind:
        raise TypeError(f"{config.__name__}: its kind field needs a string default (a Literal with that value)")

    def register(implementation: type) -> type:
        old = _REGISTRY.get(kind)
        if old is not None and (old.config.__qualname__, old.implementation.__qualname__) != (
                config.__qualname__, implementation.__qualname__):
            raise ValueError(f"controller kind {kind!r} is registered twice: {old.implementation.__module__}."
                             f"{old.implementation.__qualname__} and {implementation.__module__}.{implementation.__qualname__}")
        _REGISTRY[kind] = Registration(kind, config, implementation)
        return implementation

    return register


def _discover(kind: str | None = None) -> None:
    """Import the module a ``hil.controllers`` entry point names: the one named ``kind``, or every one (once
    per process). One kind needs only its own module: a broken plug-in of another kind (one that does not
    import) does not stop it."""
    global _discovered
    if _discovered:
        return
    if kind is not None:
        for ep in metadata.entry_points(group=ENTRY_POINT_GROUP, name=kind):
            _load(ep)
        return
    _discovered = True
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        _load(ep)


def _load(ep: metadata.EntryPoint) -> None:
    """Import an entry point's module; one that does not import is remembered, so that only a scenario of
    its own kind is refused, by name (``registration``)."""
    try:
        ep.load()
    except Exception as exc:  # ImportError, or whatever the plug-in's module raises on import
        _BROKEN[ep.name] = f"entry point {ep.value!r}: {type(exc).__name__}: {exc}"


def registration(kind: str) -> Registration:
    """The registration of ``kind``; a ValueError naming the known kinds when there is none."""
    if kind not in _REGISTRY:
        _discover(kind)
    if kind not in _REGISTRY:
        _discover()
    if kind not in _REGISTRY and kind in _BROKEN:
        raise ValueError(f"controller kind {kind!r} is installed but its module does not import ({_BROKEN[kind]})")
    if kind not in _REGISTRY:
        raise ValueError(f"unknown controller kind {kind!r}; known kinds: {', '.join(controller_kinds())}")
    return _REGISTRY[kind]


def controller_kinds() -> list[str]:
    _discover()
    return sorted(_REGISTRY)


def validate_controller(data: Any, *, resolve: bool = True, context: dict | None = None) -> ControllerConfig:
    """A scenario's ``controller:`` mapping as its kind's config (or unresolved, see the module doc)."""
    if isinstance(data, ControllerConfig):
        return data
    if not isinstance(data, dict):
        raise ValueError(f"expected a mapping with a kind, got {type(data).__name__}")
    kind = data.get("kind", DEFAULT_KIND)
    if not resolve:
        return UnresolvedController.model_validate({**data, "kind": kind})
    return registration(kind).config.model_validate({**data, "kind": kind}, context=context)


DEFAULT_KIND = "computed_torque"


def load_entry(entry: str) -> type:
    """The class an ``"pkg.module:Class"`` entry names (ValueError saying why not)."""
    module, _, name = entry.partition(":")
    if not module or not name:
        raise ValueError(f"entry {entry!r}: expected 'package.module:Class'")
    try:
        obj = importlib.import_module(module)
    except Exception as exc:  # ImportError, or whatever the plug-in's module raises on import
        raise ValueError(f"entry {entry!r}: cannot import {module}: {type(exc).__name__}: {exc}") from None
    for part in name.split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            raise ValueError(f"entry {entry!r}: {module} has no {name}")
    if not isinstance(obj, type):
        raise ValueError(f"entry {entry!r}: {name} is not a class")
    return obj


class PythonController(ControllerConfig):
    """A controller class from any importable package, its options validated by the class's own ``Params``
    model (controller.base.Controller): ``{kind: python, entry: "pkg.module:Class", params: {...}}``."""

    kind: Literal["python"] = "python"
    entry: str = Field(..., description="'package.module:Class' of a controller.base.Controller subclass")
    params: dict[str, Any] = Field(default_factory=dict, description="the class's options (its Params model)")

    @field_validator("params")
    @classmethod
    def _params(cls, v: dict, info: ValidationInfo) -> dict:
        entry = info.data.get("entry")
        if entry is None:
            return v  # the entry's own error is reported
        impl = load_entry(entry)
        params_model = getattr(impl, "Params", None)
        if params_model is None or not hasattr(params_model, "model_validate"):
            raise ValueError(f"entry {entry!r}: {impl.__name__} has no pydantic Params model (subclass controller.base.Controller)")
        # the class's own validation: its errors come out as controller.params.<field>
        return params_model.model_validate(v).model_dump(mode="json")

    @field_validator("entry")
    @classmethod
    def _entry(cls, v: str) -> str:
        load_entry(v)
        return v


def file_attachment_name(field_name: str, path: str) -> str:
    """The log attachment that holds a controller file: ``model`` + ``.npz`` -> ``model.npz``."""
    return field_name + Path(path).suffix


class ExternalController(ControllerConfig):
    """A controller the harness does not start: a process of the user's, in any language, that speaks the wire
    (docs/wire.md). The runner starts the plant and the recorder, writes ``connect.json`` in the run folder
    (namespace, endpoints, the run key's file, the wire version) and waits for the controller to join."""

    kind: Literal["external"] = "external"
    external_timeout_s: float = Field(60.0, gt=0, le=MAX_WAIT_S,
                                      description="how long the runner waits for the controller to join")


@register_controller(ExternalController)
class _External:
    @classmethod
    def from_config(cls, config, robot, **_kw):
        raise ValueError("an external controller runs in a process of its own: the harness cannot build or recompute it")
