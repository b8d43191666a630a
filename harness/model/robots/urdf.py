"""Reading a URDF file into a `Tree`: kinematics, inertials and limits; geometry is never opened.

So ``package://`` meshes need not resolve: the dynamics do not depend on them. Read here: each
``<joint>``'s type, ``<origin xyz rpy>``, ``<axis>`` and ``<limit lower upper velocity effort>``, each
``<link>``'s ``<inertial>`` (its origin may be rotated). Joints of other types (floating, planar) are
refused; ``<mimic>`` and ``<dynamics>`` are ignored (a mimic joint is locked like any joint not chosen,
and pinocchio's dynamics have no damping or friction), which `hil info` says.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from harness.contract.errors import RobotError
from harness.contract.files import ROBOT_LIMIT, read_user_bytes
from harness.model.robots.tree import CONTINUOUS_RANGE, MOVABLE, Limits, Link, Tree


def rpy_matrix(r: float, p: float, y: float) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, y, z): R = Rz(y) Ry(p) Rx(r)."""
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def read_urdf(path: Path) -> Tree:
    """The link tree of a URDF file: its links (mass, inertia), joints (origin, axis, limits) and notes on what
    was left out; a RobotError names the file, the element and the reason."""
    src = str(path)
    data = read_user_bytes(path, RobotError, limit=ROBOT_LIMIT, what="URDF")
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise RobotError(f"{src}: not a readable URDF: {exc}") from None
    if root.tag != "robot":
        raise RobotError(f"{src}: the top element is <{root.tag}>, a URDF's is <robot>")
    rd = _Reader(src)
    links = _links(root, rd)
    notes = _joints(root, links, rd)
    roots = [lk for lk in links.values() if lk.parent is None]
    if len(roots) != 1:
        names = ", ".join(repr(lk.name) for lk in roots[:5])
        raise RobotError(f"{src}: the links form {len(roots)} trees (roots {names}); a robot is one tree")
    return Tree(src, _parents_first(src, roots[0].name, links), notes=notes)


class _Reader:
    """Attribute readers that name the file in their errors."""

    def __init__(self, src: str) -> None:
        self.src = src

    # plain floats, and numpy only where a matrix is made: a file of 100k links spends its time here
    def floats(self, el: ET.Element | None, attr: str, n: int, where: str) -> tuple[float, ...]:
        text = None if el is None else el.get(attr)
        if text is None:
            return (0.0,) * n
        try:
            v = tuple(float(x) for x in text.split())
        except ValueError:
            raise RobotError(f"{self.src}: {where}: {attr}={text!r} is not {n} numbers") from None
        if len(v) != n or not all(math.isfinite(x) for x in v):
            raise RobotError(f"{self.src}: {where}: {attr}={text!r} is not {n} finite numbers")
        return v

    def origin(self, el: ET.Element | None, where: str) -> np.ndarray:
        o = None if el is None else el.find("origin")
        t = np.eye(4)
        if o is not None:
            rpy = self.floats(o, "rpy", 3, where)
            if any(rpy):
                t[:3, :3] = rpy_matrix(*rpy)
            t[:3, 3] = self.floats(o, "xyz", 3, where)
        return t


def _links(root: ET.Element, rd: _Reader) -> dict[str, Link]:
    """Every <link>, by name, with its inertial if it has one (not yet joined)."""
    links: dict[str, Link] = {}
    for el in root.findall("link"):
        name = el.get("name")
        if not name:
            raise RobotError(f"{rd.src}: a <link> has no name")
        lk = Link(name, None, None, element=f'link "{name}"')
        inertial = el.find("inertial")
        if inertial is not None:
            _inertial(lk, inertial, rd)
        if name in links:
            raise RobotError(f"{rd.src}: two links named {name!r}")
        links[name] = lk
    return links


def _inertial(lk: Link, inertial: ET.Element, rd: _Reader) -> None:
    """A link's mass, centre of mass and inertia (in the link frame) from its <inertial>."""
    src, where = rd.src, f'link "{lk.name}" <inertial>'
    mass_el = inertial.find("mass")
    if mass_el is None or mass_el.get("value") is None:
        raise RobotError(f"{src}: {where} has no <mass value=...>")
    lk.mass = rd.floats(mass_el, "value", 1, where)[0]
    if lk.mass < 0:
        raise RobotError(f"{src}: {where}: negative mass {lk.mass}")
    i = inertial.find("inertia")
    if i is None:
        raise RobotError(f"{src}: {where} has no <inertia>")
    try:
        ixx, iyy, izz, ixy, ixz, iyz = (float(i.attrib[k]) for k in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz"))
    except KeyError as exc:
        raise RobotError(f"{src}: {where} <inertia> has no {exc.args[0]}") from None
    except ValueError as exc:
        raise RobotError(f"{src}: {where} <inertia>: {exc}") from None
    frame = rd.origin(inertial, where)
    r = frame[:3, :3]
    lk.com = frame[:3, 3]
    lk.inertia = r @ np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]) @ r.T
    lk.has_inertial = True


def _joints(root: ET.Element, links: dict[str, Link], rd: _Reader) -> list[str]:
    """Join the links by every <joint> (each child link gets its parent, joint, origin, axis, limits); the notes
    on what was left out (mimics, damping and friction)."""
    src = rd.src
    notes: list[str] = []
    damped: list[str] = []
    seen: set[str] = set()
    for el in root.findall("joint"):
        name, kind = el.get("name"), el.get("type")
        where = f'joint "{name}"'
        if not name:
            raise RobotError(f"{src}: a <joint> has no name")
        if name in seen:
            raise RobotError(f"{src}: two joints named {name!r}")
        seen.add(name)
        if kind not in (*MOVABLE, "fixed"):
            raise RobotError(f"{src}: {where} is of type {kind!r}; an arm's joints are revolute, continuous, "
                             "prismatic or fixed")
        lk = links[_child_of(el, links, where, src)]
        if lk.parent is not None:
            raise RobotError(f"{src}: link {lk.name!r} is the child of two joints ({lk.joint!r} and {name!r})")
        lk.parent, lk.joint, lk.kind, lk.element = el.find("parent").get("link"), name, kind, where
        lk.origin = rd.origin(el, where)
        if kind in MOVABLE:
            axis = np.array(rd.floats(el.find("axis"), "xyz", 3, where) if el.find("axis") is not None else (1.0, 0, 0))
            norm = float(np.linalg.norm(axis))
            if norm < 1e-9:
                raise RobotError(f"{src}: {where}: <axis xyz> is zero")
            lk.axis = axis / norm
            lk.limits = _limits(el.find("limit"), kind, f"{src}: {where} <limit>")
            if el.find("mimic") is not None:
                notes.append(f"{where} mimics another joint: held fixed unless chosen (then driven on its own)")
        dyn = el.find("dynamics")
        if dyn is not None and any(dyn.get(a, "0").strip() not in ("0", "0.0", "") for a in ("damping", "friction")):
            damped.append(name)
    if damped:
        notes.append(f"<dynamics> damping/friction left out (pinocchio's dynamics have no such term): {', '.join(damped)}")
    return notes


def _child_of(el: ET.Element, links: dict[str, Link], where: str, src: str) -> str:
    """A joint's child link, once its parent and child are both links of the file."""
    parent_el, child_el = el.find("parent"), el.find("child")
    parent = None if parent_el is None else parent_el.get("link")
    child = None if child_el is None else child_el.get("link")
    for role, link in (("parent", parent), ("child", child)):
        if link not in links:
            raise RobotError(f"{src}: {where}: its {role} link {link!r} is not a <link> of the file")
    return child


def _limits(el: ET.Element | None, kind: str, where: str) -> Limits:
    def get(attr: str) -> float | None:
        text = None if el is None else el.get(attr)
        if text is None:
            return None
        try:
            v = float(text)
        except ValueError:
            raise RobotError(f"{where}: {attr}={text!r} is not a number") from None
        if not math.isfinite(v):
            raise RobotError(f"{where}: {attr}={text!r} is not finite")
        return v

    lim = Limits(get("lower"), get("upper"), get("velocity"), get("effort"))
    if kind == "continuous" and (lim.lower is None or lim.upper is None or lim.lower >= lim.upper):
        lim.lower, lim.upper = CONTINUOUS_RANGE
    return lim


def _parents_first(src: str, root: str, links: dict[str, Link]) -> dict[str, Link]:
    kids: dict[str, list[str]] = {}
    for lk in links.values():
        if lk.parent is not None:
            kids.setdefault(lk.parent, []).append(lk.name)
    ordered: dict[str, Link] = {}
    stack = [root]
    while stack:  # depth first, children in file order: the joint order pinocchio's URDF parser uses
        name = stack.pop()
        ordered[name] = links[name]
        stack.extend(reversed(kids.get(name, [])))
    if len(ordered) != len(links):
        lost = sorted(set(links) - set(ordered))
        raise RobotError(f"{src}: links not reachable from the root {root!r} (a joint cycle?): {', '.join(lost[:5])}")
    return ordered
