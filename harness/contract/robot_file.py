"""An arm described in a file of its own: how a scenario (``robot:``) or ``--robot`` names it.

Three spellings, one meaning:

- a built-in name (``serial_3r`` .. ``serial_7r``, ``fr3``);
- a path to a URDF (``.urdf``) or MJCF (``.xml``, ``.mjcf``) file, or to a robot mapping file
  (``.yaml``/``.yml``, holding the mapping below); relative to the scenario that names it, or to the
  working folder on a command line;
- a mapping ``{file, name, ee_frame, joints, q_home, tau_rate_max, limits}``: every key but ``file`` is
  optional.

What the file says (joints, limits, inertials) is read by harness.model.robots; this module is the
schema only, so that scenarios validate without MuJoCo or pinocchio.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, ValidationError

from harness.contract.errors import RobotError
from harness.contract.files import load_yaml
from harness.contract.strict import Strict

DESCRIPTION_SUFFIXES = (".urdf", ".xml", ".mjcf")
MAPPING_SUFFIXES = (".yaml", ".yml")


class JointLimitsOverride(Strict):
    """Limits the file lacks (or that this test should use instead): each one optional."""

    q_min: float | None = Field(None, description="rad")
    q_max: float | None = Field(None, description="rad")
    dq_max: float | None = Field(None, gt=0, description="rad/s")
    tau_max: float | None = Field(None, gt=0, description="Nm")


class RobotFile(Strict):
    file: str = Field(..., description="the URDF or MJCF file (absolute once anchored)")
    name: str | None = Field(None, pattern=r"^[A-Za-z0-9_.-]+$", description="default: the file's stem")
    ee_frame: str | None = Field(None, description="a link (or MJCF site); default: the tip of the longest hinge chain")
    joints: list[str] | None = Field(None, min_length=1, description="the driven joints; the others are locked")
    q_home: list[float] | None = Field(None, description="rad, one per driven joint")
    tau_rate_max: float | None = Field(None, gt=0, description="Nm/s")
    limits: dict[str, JointLimitsOverride] = {}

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


def anchor_robot(value: object, folder: Path) -> object:
    """A scenario's ``robot`` value with a relative file path made absolute against ``folder``."""
    if isinstance(value, str) and is_robot_path(value) and not Path(value).is_absolute():
        return str((folder / value).resolve())
    if isinstance(value, dict) and isinstance(value.get("file"), str) and not Path(value["file"]).is_absolute():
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
            raise RobotError(_problems("robot mapping", exc)) from None
    path = Path(spec)
    if path.suffix.lower() not in MAPPING_SUFFIXES:
        return RobotFile(file=str(path))
    data = load_yaml(path, RobotError, what="robot mapping")
    if not isinstance(data, dict):
        raise RobotError(f"{path}: expected a robot mapping (file, ee_frame, joints, ...), got {type(data).__name__}")
    try:
        return RobotFile.model_validate(anchor_robot(data, path.parent))
    except ValidationError as exc:
        raise RobotError(_problems(str(path), exc)) from None


def _problems(source: str, exc: ValidationError) -> str:
    lines = [f"{source}: {len(exc.errors())} problem(s):"]
    lines += [f"  field {'.'.join(str(p) for p in err['loc']) or '(top level)'}: {err['msg']}" for err in exc.errors()]
    return "\n".join(lines)
