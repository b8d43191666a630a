"""The robot description formats, one entry each: how its files are read, and who else reads them.

A file is taken by its suffix to its format's reader, which makes the `Tree` the rest of
harness.model.robots works on (from_file: the choices, the written MJCF). When a parser that is not this
project's reads the format too, the agreement check (harness.model.robots.agree) sets its reading of the
source beside the written file's in MuJoCo and in pinocchio; a format without one still has the written
file checked in MuJoCo against pinocchio. The suffixes a scenario may name are the contract's
(harness.contract.robot_file.DESCRIPTION_SUFFIXES, schema only); tests/test_robot_formats.py holds them to
this registry's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from harness.contract.errors import RobotError
from harness.model.robots.agree import ForeignReading, mjcf_in_mujoco, urdf_in_pinocchio
from harness.model.robots.mjcf_source import read_mjcf
from harness.model.robots.tree import Tree
from harness.model.robots.urdf import read_urdf


@dataclass(frozen=True)
class Foreign:
    """The source read by a parser not ours: its name in the agreement check's messages ("the source in ...") and
    the dynamics of the driven joints it gives, the others held where the importer locks them."""

    by: str
    dynamics: ForeignReading


@dataclass(frozen=True)
class LimitSources:
    """Where a file of the format gives each limit: an error for a missing one names it."""

    q_min: str
    q_max: str
    dq_max: str
    tau_max: str


@dataclass(frozen=True)
class RobotFormat:
    name: str
    suffixes: tuple[str, ...]  # lower case, with the dot
    read: Callable[[Path], Tree]  # RobotError naming the file, the element and the reason
    foreign: Foreign | None  # None: no parser but ours reads it
    limits: LimitSources


FORMATS: tuple[RobotFormat, ...] = (
    RobotFormat("URDF", (".urdf",), read_urdf, Foreign("pinocchio's URDF parser", urdf_in_pinocchio),
                LimitSources("<limit lower>", "<limit upper>", "<limit velocity>", "<limit effort>")),
    RobotFormat("MJCF", (".xml", ".mjcf"), read_mjcf, Foreign("MuJoCo", mjcf_in_mujoco),
                LimitSources("the joint's range", "the joint's range", "MJCF has no element for it",
                             "an actuator's force or control range")),
)


def format_of(path: Path) -> RobotFormat:
    """The format of a description file, by its suffix (case aside, as the contract's ``is_robot_path``)."""
    name = path.name.lower()
    for fmt in FORMATS:
        if name.endswith(fmt.suffixes):
            return fmt
    known = ", ".join(f"{s} ({fmt.name})" for fmt in FORMATS for s in fmt.suffixes)
    raise RobotError(f"{path}: not a robot description the harness reads; those end in {known}")
