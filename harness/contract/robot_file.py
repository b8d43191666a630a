"""An arm described in a file of its own: how a scenario (``robot:``) or ``--robot`` names it.

Three spellings, one meaning:

- a built-in name (``serial_3r`` .. ``serial_7r``, ``fr3``);
- a path to a robot description (``DESCRIPTION_SUFFIXES``: URDF ``.urdf``, MJCF ``.xml``/``.mjcf``), or to a
  robot mapping file (``.yaml``/``.yml``, holding the mapping below); relative to the scenario that names it,
  or to the working folder on a command line;
- a mapping ``{file, name, ee_frame, joints, q_home, tau_rate_max, limits, dynamics}``: every key but ``file`` is
  optional; ``file`` is a description's path or a built-in name (``fr3_lab.yaml``: ``{file: fr3, dynamics: ...}``).

``dynamics`` is what the description does not carry and a real arm's drives have, as one lab measured it
(``hil calibrate`` writes it): per joint rotor inertia (MuJoCo ``armature``), viscous damping and Coulomb
friction (``frictionloss``), a payload at the end effector, and the command-to-torque delay. Every process
reads it: the sim plant steps it in MuJoCo, pinocchio takes the armature into M(q).

What the file says (joints, limits, inertials) is read by harness.model.robots, each format by its reader
(harness.model.robots.formats, whose suffixes are these); this module is the schema only, so that scenarios
validate without MuJoCo or pinocchio.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, ValidationError, field_validator

from harness.contract.errors import RobotError
from harness.contract.files import load_yaml
from harness.contract.strict import Strict

DESCRIPTION_SUFFIXES = (
    ".urdf",  # URDF
    ".xml", ".mjcf",  # MJCF
)
MAPPING_SUFFIXES = (".yaml", ".yml")
# what --robot takes, in the help of every command that has one: the suffixes from the lists above
ROBOT_ARGUMENT = (f"a built-in name (serial_3r .. serial_7r, fr3), a robot description file "
                  f"({', '.join(DESCRIPTION_SUFFIXES)}) or a robot mapping ({', '.join(MAPPING_SUFFIXES)})")


class JointLimitsOverride(Strict):
    """Limits the file lacks (or that this test should use instead): each one optional."""

    q_min: float | None = Field(None, description="rad")
    q_max: float | None = Field(None, description="rad")
    dq_max: float | None = Field(None, gt=0, description="rad/s")
    tau_max: float | None = Field(None, gt=0, description="Nm")


class Payload(Strict):
    mass: float = Field(..., ge=0, description="kg")
    com: list[float] = Field([0.0, 0.0, 0.0], min_length=3, max_length=3,
                             description="m, in the end-effector site's frame")


class Dynamics(Strict):
    """The arm's drives and load beyond its description; lists have one value per driven joint. The values
    replace what the description had."""

    armature: list[float] | None = Field(None, description="kg m^2 per joint: rotor inertia, reflected")
    damping: list[float] | None = Field(None, description="N m s/rad per joint: viscous")
    frictionloss: list[float] | None = Field(None, description="N m per joint: Coulomb friction")
    payload: Payload | None = None
    delay_ms: float = Field(0.0, ge=0, le=1000, description="command-to-torque delay the sim plant adds, ms")
    # what a calibration measured: each parameter's 95 % interval ([lo, hi] per value, null where not identified)
    intervals: dict[str, list[list[float] | None] | list[float] | None] = {}
    fitted_from: list[str] = Field([], description="the logs the values were fitted from")

    @field_validator("armature", "damping", "frictionloss")
    @classmethod
    def _non_negative(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and any(x < 0 for x in v):
            raise ValueError("must be >= 0 on every joint")
        return v

    def per_joint(self, nq: int, source: str) -> None:
        """RobotError unless every per-joint list has ``nq`` values."""
        for name in ("armature", "damping", "frictionloss"):
            v = getattr(self, name)
            if v is not None and len(v) != nq:
                raise RobotError(f"{source}: field dynamics.{name}: {len(v)} values, the arm has {nq} driven joints")


class RobotFile(Strict):
    file: str = Field(..., description="the description file (absolute once anchored) or a built-in arm's name")
    name: str | None = Field(None, pattern=r"^[A-Za-z0-9_.-]+$", description="default: the file's stem")
    ee_frame: str | None = Field(None, description="a link (or MJCF site); default: the tip of the longest hinge chain")
    joints: list[str] | None = Field(None, min_length=1, description="the driven joints; the others are locked")
    q_home: list[float] | None = Field(None, description="rad, one per driven joint")
    tau_rate_max: float | None = Field(None, gt=0, description="Nm/s")
    limits: dict[str, JointLimitsOverride] = {}
    dynamics: Dynamics | None = None

    @property
    def label(self) -> str:
        return self.name or Path(self.file).stem


RobotSpec = str | RobotFile


def is_robot_path(value: str) -> bool:
    """A path to a robot file rather than a built-in name (those have no suffix)."""
    return value.lower().endswith(DESCRIPTION_SUFFIXES + MAPPING_SUFFIXES)


def robot_label(spec: RobotSpec | dict) -> str:
    """What the arm is called in summaries and model files: the name, or the file's stem."""
    if isinstance(spec, RobotFile):
        return spec.label
    if isinstance(spec, dict):
        return robot_file(spec).label
    return Path(spec).stem if is_robot_path(spec) else spec


def builtin_base(spec: RobotSpec | dict) -> str | None:
    """The built-in arm a spec stands on: its name, or a mapping's ``file`` when that is one (``fr3_lab.yaml``:
    ``{file: fr3, dynamics: ...}`` is the FR3 with its drives measured); None for an arm from a file."""
    if isinstance(spec, str) and not is_robot_path(spec):
        return spec
    rf = robot_file(spec)
    return None if is_robot_path(rf.file) else rf.file


def payload_of(spec: RobotSpec | dict) -> Payload | None:
    """The payload a spec's dynamics block carries (None: none, or a massless one)."""
    if isinstance(spec, str) and not is_robot_path(spec):
        return None
    dyn = robot_file(spec).dynamics
    return dyn.payload if dyn is not None and dyn.payload is not None and dyn.payload.mass > 0 else None


def anchor_robot(value: object, folder: Path) -> object:
    """A scenario's ``robot`` value with a relative file path made absolute against ``folder``."""
    if isinstance(value, str) and is_robot_path(value) and not Path(value).is_absolute():
        return str((folder / value).resolve())
    if (isinstance(value, dict) and isinstance(value.get("file"), str) and is_robot_path(value["file"])
            and not Path(value["file"]).is_absolute()):
        return {**value, "file": str((folder / value["file"]).resolve())}
    return value


def robot_file(spec: RobotSpec | dict) -> RobotFile:
    """The mapping behind a path or a mapping: a ``.yaml`` file is read, its ``file`` taken relative to it."""
    if isinstance(spec, RobotFile):
        return spec
    if isinstance(spec, dict):
        try:
            return RobotFile.model_validate(spec)
        except ValidationError as exc:
            raise RobotError(problems_of("robot mapping", exc)) from None
    path = Path(spec)
    if path.suffix.lower() not in MAPPING_SUFFIXES:
        return RobotFile(file=str(path))
    data = load_yaml(path, RobotError, what="robot mapping")
    if not isinstance(data, dict):
        raise RobotError(f"{path}: expected a robot mapping (file, ee_frame, joints, ...), got {type(data).__name__}")
    try:
        return RobotFile.model_validate(anchor_robot(data, path.parent))
    except ValidationError as exc:
        raise RobotError(problems_of(str(path), exc)) from None


def problems_of(source: str, exc: ValidationError) -> str:
    """A pydantic error as one message: the source, then a line per field and its reason."""
    lines = [f"{source}: {len(exc.errors())} problem(s):"]
    lines += [f"  field {'.'.join(str(p) for p in err['loc']) or '(top level)'}: {err['msg']}" for err in exc.errors()]
    return "\n".join(lines)
