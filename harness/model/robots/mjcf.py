"""Writing the MJCF files both MuJoCo and pinocchio load.

Only the subset of MJCF that pinocchio's parser reads the same way MuJoCo does:
radians, explicit quaternions, explicit inertials (never from geoms), hinge
joints, sites for frames. Figures MJCF has no element for (velocity and torque
limits, the torque-rate limit, the end-effector site's name) go in `<custom>`
numerics and texts: MuJoCo keeps them in the compiled model, pinocchio ignores
them, and the file stays the only place they are written down.

Output is deterministic (fixed attribute order, shortest round-trip float
text), so the same parameters give byte-identical files and stable hashes.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

# names of the custom fields the loader reads back (harness.model.robots.load_robot)
DQ_MAX = "hil_dq_max"
TAU_MAX = "hil_tau_max"
TAU_RATE_MAX = "hil_tau_rate_max"
EE_FRAME = "hil_ee_frame"
HOME_KEY = "home"

# visual-only geometry: never collides, carries no mass (inertiafromgeom is off)
_GEOM = {"contype": "0", "conaffinity": "0", "group": "1", "rgba": "0.7 0.7 0.75 1"}


def num(*xs: float) -> str:
    """Space-separated shortest round-trip text of floats ('0.33', '1e-06')."""
    return " ".join(_one(x) for x in xs)


def _one(x: float) -> str:
    x = float(x)
    if x == 0.0:
        return "0"  # also folds -0.0, so signs of zeros never change a file
    if x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(x)


@dataclass(frozen=True)
class JointLimits:
    """Per joint, in the order the joints appear in the kinematic tree."""

    name: str
    q_min: float
    q_max: float
    dq_max: float
    tau_max: float


def new_model(name: str, timestep: float = 0.001) -> tuple[ET.Element, ET.Element]:
    """The `<mujoco>` root and its `<worldbody>`."""
    root = ET.Element("mujoco", {"model": name})
    # inertiafromgeom false: the geoms are drawings, the inertials are the robot
    ET.SubElement(root, "compiler", {"angle": "radian", "inertiafromgeom": "false", "autolimits": "true"})
    # gravity and integrator spelled out so the file says what the plant does
    ET.SubElement(root, "option", {"timestep": num(timestep), "gravity": "0 0 -9.81", "integrator": "Euler"})
    world = ET.SubElement(root, "worldbody")
    return root, world


def body(parent: ET.Element, name: str, pos: Sequence[float], quat: Sequence[float] | None = None) -> ET.Element:
    attrs = {"name": name, "pos": num(*pos)}
    if quat is not None and tuple(quat) != (1.0, 0.0, 0.0, 0.0):
        attrs["quat"] = num(*quat)
    return ET.SubElement(parent, "body", attrs)


def hinge(parent: ET.Element, lim: JointLimits, axis: Sequence[float], pos: Sequence[float] | None = None,
          armature: float = 0.0) -> ET.Element:
    # no damping or friction: pinocchio's ABA would not see them (armature it does: both add it to M(q))
    attrs = {"name": lim.name, "type": "hinge", "axis": num(*axis), "range": num(lim.q_min, lim.q_max)}
    if pos is not None and any(pos):
        attrs["pos"] = num(*pos)
    if armature:
        attrs["armature"] = num(armature)
    return ET.SubElement(parent, "joint", attrs)


def inertial(parent: ET.Element, pos: Sequence[float], mass: float, full: Sequence[float]) -> ET.Element:
    """`full` is (ixx, iyy, izz, ixy, ixz, iyz) about the COM, in the body frame."""
    ixx, iyy, izz, ixy, ixz, iyz = full
    attrs = {"pos": num(*pos), "mass": num(mass)}
    if ixy == 0.0 and ixz == 0.0 and iyz == 0.0:
        attrs["diaginertia"] = num(ixx, iyy, izz)
    else:
        attrs["fullinertia"] = num(ixx, iyy, izz, ixy, ixz, iyz)
    return ET.SubElement(parent, "inertial", attrs)


def capsule(parent: ET.Element, name: str, a: Sequence[float], b: Sequence[float], radius: float) -> ET.Element:
    return ET.SubElement(
        parent, "geom", {"name": name, "type": "capsule", "fromto": num(*a, *b), "size": num(radius), **_GEOM}
    )


def sphere(parent: ET.Element, name: str, pos: Sequence[float], radius: float) -> ET.Element:
    return ET.SubElement(parent, "geom", {"name": name, "type": "sphere", "pos": num(*pos), "size": num(radius), **_GEOM})


def site(parent: ET.Element, name: str, pos: Sequence[float]) -> ET.Element:
    return ET.SubElement(parent, "site", {"name": name, "pos": num(*pos), "size": "0.01"})


def finish(
    root: ET.Element,
    joints: Sequence[JointLimits],
    q_home: Iterable[float],
    ee_site: str,
    tau_rate_max: float | None = None,
) -> str:
    """Add motors, the custom limits and the home keyframe; return the file text."""
    act = ET.SubElement(root, "actuator")
    for j in joints:
        # gear 1 and no ctrl/force range: ctrl is the joint torque, the plant clamps it itself
        ET.SubElement(act, "motor", {"name": j.name, "joint": j.name, "gear": "1", "ctrllimited": "false"})
    custom = ET.SubElement(root, "custom")
    ET.SubElement(custom, "numeric", {"name": DQ_MAX, "size": str(len(joints)), "data": num(*(j.dq_max for j in joints))})
    ET.SubElement(custom, "numeric", {"name": TAU_MAX, "size": str(len(joints)), "data": num(*(j.tau_max for j in joints))})
    if tau_rate_max is not None:
        ET.SubElement(custom, "numeric", {"name": TAU_RATE_MAX, "size": "1", "data": num(tau_rate_max)})
    ET.SubElement(custom, "text", {"name": EE_FRAME, "data": ee_site})
    keys = ET.SubElement(root, "keyframe")
    ET.SubElement(keys, "key", {"name": HOME_KEY, "qpos": num(*q_home)})
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="unicode") + "\n"
