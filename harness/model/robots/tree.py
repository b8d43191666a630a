"""An arm read from somebody else's file, as a tree of rigid links; and the one MJCF file made of it.

Every format's reader (harness.model.robots.formats: urdf, mjcf_source) produces a `Tree`; `write_mjcf`
turns it into the subset of MJCF that MuJoCo and pinocchio read the same way (harness.model.robots.mjcf).
On the way every link not moved by a chosen joint is welded to the link that carries it: fixed joints, and
locked joints (gripper fingers, joints the user did not pick) at their lock value. So the written file has
one body per chosen joint, its inertia the sum of everything riding on it, and the end effector as a site.

Frames follow URDF: a link's frame is its parent joint's frame; `origin` places it in the parent link's
frame at joint zero; the joint turns (or slides) about `axis`, through `axis_point`, both in the link's
frame (MJCF joints may sit off the body origin; URDF ones never do).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np

from harness.contract.errors import RobotError
from harness.model.robots import mjcf

HINGES = ("revolute", "continuous")
# a hinge named like one of these opens a gripper: the arm ends before it (a jaw is a tool, not a joint of the arm)
TOOL_JOINT_WORDS = ("gripper", "finger", "jaw")
MOVABLE = (*HINGES, "prismatic")
# a continuous joint has no position limit; the harness needs one for its checks and its excitation
CONTINUOUS_RANGE = (-2 * math.pi, 2 * math.pi)


@dataclass
class Limits:
    """A joint's limits as the file gives them; None where it says nothing."""

    lower: float | None = None
    upper: float | None = None
    velocity: float | None = None
    effort: float | None = None


@dataclass
class Link:
    name: str
    parent: str | None  # None: the root, fixed to the world
    joint: str | None  # the joint from the parent; None for the root
    kind: str = "fixed"  # fixed, revolute, continuous, prismatic
    origin: np.ndarray = field(default_factory=lambda: np.eye(4))  # parent link -> this link at joint zero
    axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    axis_point: np.ndarray = field(default_factory=lambda: np.zeros(3))
    limits: Limits = field(default_factory=Limits)
    mass: float = 0.0
    com: np.ndarray = field(default_factory=lambda: np.zeros(3))  # in the link frame
    inertia: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))  # about the COM, link-frame axes
    has_inertial: bool = False
    armature: float = 0.0  # rotor inertia on the joint (MJCF); MuJoCo and pinocchio both add it to M(q)
    element: str = ""  # how the file names it, for errors: 'joint "x"', 'body "y"'


@dataclass
class Tree:
    source: str  # the file, for messages
    links: dict[str, Link]  # in file order, parents before children
    home: dict[str, float] = field(default_factory=dict)  # joint -> value, when the file has a home pose
    tau_rate_max: float | None = None
    ee_site: str | None = None  # the end effector the file names (this project's MJCF files do)
    sites: dict[str, tuple[str, np.ndarray]] = field(default_factory=dict)  # MJCF site -> (its body, body -> site)
    notes: list[str] = field(default_factory=list)  # what was read but left out, for `hil info`
    # by parent and by joint, made on the first question (the links are settled by then): a file of 100k links
    # asked per link must not scan them all each time
    _kids: dict[str, list[Link]] | None = field(default=None, init=False, repr=False, compare=False)
    _by_joint: dict[str, Link] | None = field(default=None, init=False, repr=False, compare=False)

    def _index(self) -> None:
        self._kids, self._by_joint = {}, {}
        for lk in self.links.values():
            if lk.parent is not None:
                self._kids.setdefault(lk.parent, []).append(lk)
            if lk.joint is not None:
                self._by_joint.setdefault(lk.joint, lk)

    def frame(self, name: str) -> tuple[str, np.ndarray]:
        """A link or site by name: (the link it is on, link -> frame)."""
        if name in self.links:
            return name, np.eye(4)
        if name in self.sites:
            return self.sites[name]
        raise KeyError(name)

    def frame_names(self) -> list[str]:
        return [*self.links, *self.sites]

    def children(self, name: str) -> list[Link]:
        if self._kids is None:
            self._index()
        return list(self._kids.get(name, []))

    def path(self, name: str) -> list[Link]:
        """Root -> `name`, both included."""
        out = []
        lk: Link | None = self.links[name]
        while lk is not None:
            out.append(lk)
            lk = self.links[lk.parent] if lk.parent is not None else None
        return out[::-1]

    def joint_names(self) -> list[str]:
        return [lk.joint for lk in self.links.values() if lk.kind in MOVABLE]

    def link_of_joint(self, joint: str) -> Link:
        if self._by_joint is None:
            self._index()
        return self._by_joint[joint]


# ---------------------------------------------------------------- choosing the arm in the tree


def default_ee(tree: Tree) -> str:
    """The tip of the longest chain of hinges, followed down fixed joints to its tool frame.

    The first link reached through the most hinges, and no other movable joint, ends the arm; from there,
    down a fixed joint while there is one only, or one only that carries no mass (a frame such as a TCP,
    beside gripper links that weigh something). A hinge named as a gripper's (``TOOL_JOINT_WORDS``) and
    whatever hangs from it are not the arm: the SO-101's jaw and the Z1's gripper are locked, not driven.
    """
    if tree.ee_site is not None:
        return tree.ee_site
    best, best_n = None, -1
    # one pass, parents first: each link's hinge count from its parent's (None: a prismatic joint on the way),
    # not a walk to the root per link, which is quadratic in a long chain
    hinges: dict[str, int | None] = {}
    for lk in tree.links.values():
        above = 0 if lk.parent is None else hinges[lk.parent]
        n = None if above is None or lk.kind == "prismatic" or is_tool_joint(lk) else above + (lk.kind in HINGES)
        hinges[lk.name] = n
        if n is not None and n > best_n:
            best, best_n = lk, n
    if best is None or best_n == 0:
        raise RobotError(f"{tree.source}: no revolute or continuous joint: not an arm the harness can drive")
    while True:
        fixed = [c for c in tree.children(best.name) if c.kind == "fixed"]
        frames = [c for c in fixed if c.mass == 0.0]
        nxt = fixed[0] if len(fixed) == 1 else frames[0] if len(frames) == 1 else None
        if nxt is None:
            return best.name
        best = nxt


def is_tool_joint(lk: Link) -> bool:
    """Whether the hinge into ``lk`` opens a gripper (by its joint's name)."""
    return lk.kind in HINGES and lk.joint is not None and any(w in lk.joint.lower() for w in TOOL_JOINT_WORDS)


def arm_joints(tree: Tree, ee: str) -> list[str]:
    """The hinges between the root and the frame `ee`, root first."""
    path = tree.path(tree.frame(ee)[0])
    for lk in path:
        if lk.kind == "prismatic":
            raise RobotError(f"{tree.source}: {lk.element} on the way to {ee!r} is prismatic; only hinge joints are "
                             "driven: give the robot mapping's joints to choose the arm's")
    return [lk.joint for lk in path if lk.kind in HINGES]


def lock_value(lk: Link) -> float:
    """Where a joint not driven by the harness is held: zero, or the nearest end of its range."""
    lo = lk.limits.lower if lk.limits.lower is not None else -math.inf
    hi = lk.limits.upper if lk.limits.upper is not None else math.inf
    return float(min(max(0.0, lo), hi))


# ---------------------------------------------------------------- rigid-body algebra


def transform(rot: np.ndarray, pos: Sequence[float]) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = rot, pos
    return t


def axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, np.asarray(axis, float), angle)
    return quat_matrix(quat)


def quat_matrix(quat: Sequence[float]) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, float))
    return mat.reshape(3, 3)


def matrix_quat(rot: np.ndarray) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rot, float).reshape(9))
    return quat


def joint_motion(lk: Link, value: float) -> np.ndarray:
    """The joint's own motion at `value`, in the link frame: turn about (or slide along) its axis."""
    if lk.kind == "prismatic":
        return transform(np.eye(3), lk.axis * value)
    r = axis_angle(lk.axis, value)
    return transform(r, lk.axis_point - r @ lk.axis_point)


@dataclass
class Body:
    """One body of the written file: a driven joint and everything welded to it."""

    link: Link
    parent: Body | None
    pose: np.ndarray  # the parent body's frame -> this body's frame, joint at zero
    mass: float = 0.0
    com: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inertia: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))


def weld(tree: Tree, joints: Sequence[str]) -> tuple[list[Body], dict[str, tuple[Body | None, np.ndarray]]]:
    """Bodies for the driven `joints` (in tree order) and, for every link, (its body, body -> link).

    A link's body is None when it rides on the world (the base)."""
    driven = set(joints)
    bodies: list[Body] = []
    carrier: dict[str, tuple[Body | None, np.ndarray]] = {}
    for lk in tree.links.values():
        if lk.parent is None:
            carrier[lk.name] = (None, np.eye(4))
            continue
        pbody, p_to_parent = carrier[lk.parent]
        if lk.joint in driven:
            b = Body(lk, pbody, p_to_parent @ lk.origin)
            bodies.append(b)
            carrier[lk.name] = (b, np.eye(4))
        else:
            motion = np.eye(4) if lk.kind == "fixed" else joint_motion(lk, lock_value(lk))
            carrier[lk.name] = (pbody, p_to_parent @ lk.origin @ motion)
    for lk in tree.links.values():
        b, pose = carrier[lk.name]
        if b is not None and lk.mass > 0.0:
            _add_mass(b, lk, pose)
    return bodies, carrier


def _add_mass(b: Body, lk: Link, pose: np.ndarray) -> None:
    r, p = pose[:3, :3], pose[:3, 3]
    b.mass, b.com, b.inertia = combine_inertias(b.mass, b.com, b.inertia, lk.mass, r @ lk.com + p, r @ lk.inertia @ r.T)


def combine_inertias(m1: float, c1: np.ndarray, i1: np.ndarray, m2: float, c2: np.ndarray, i2: np.ndarray
                     ) -> tuple[float, np.ndarray, np.ndarray]:
    """Two rigid bodies welded together, all in one frame: (mass, COM, inertia about the new COM)."""
    total = m1 + m2
    com = (m1 * np.asarray(c1) + m2 * np.asarray(c2)) / total
    return total, com, _shift(i1, m1, c1 - com) + _shift(i2, m2, c2 - com)


def _shift(inertia: np.ndarray, mass: float, d: np.ndarray) -> np.ndarray:
    """Parallel axes: inertia about a point `d` away from the COM."""
    return inertia + mass * (float(d @ d) * np.eye(3) - np.outer(d, d))


# ---------------------------------------------------------------- the written file


@dataclass(frozen=True)
class Arm:
    """The choices made on a tree: which joints move, where the end effector is, the limits and the home pose."""

    name: str
    joints: tuple[str, ...]
    limits: tuple[mjcf.JointLimits, ...]
    q_home: tuple[float, ...]
    ee_frame: str
    tau_rate_max: float | None


def write_mjcf(tree: Tree, arm: Arm) -> str:
    bodies, carrier = weld(tree, arm.joints)
    by_joint = {lim.name: lim for lim in arm.limits}
    root, world = mjcf.new_model(arm.name)
    root.insert(0, ET.Comment(f" written by harness.model.robots from {tree.source}; the source is the "
                              "description of record "))
    elements: dict[int, ET.Element] = {}
    for b in bodies:
        parent = world if b.parent is None else elements[id(b.parent)]
        if b.parent is not None:
            _draw(parent, b.parent.link.name, b.pose[:3, 3])
        el = mjcf.body(parent, b.link.name, b.pose[:3, 3], _tidy(matrix_quat(b.pose[:3, :3])))
        mjcf.hinge(el, by_joint[b.link.joint], _tidy(b.link.axis), pos=_tidy(b.link.axis_point),
                   armature=b.link.armature)
        if not b.link.has_inertial:
            raise RobotError(f"{tree.source}: link {b.link.name!r} (moved by {b.link.element}) has no <inertial>")
        if b.mass <= 0.0:
            raise RobotError(f"{tree.source}: link {b.link.name!r} (moved by {b.link.element}) has no mass, and "
                             "nothing with mass is fixed to it")
        mjcf.inertial(el, _tidy(b.com), b.mass, _full(b.inertia))
        elements[id(b)] = el
    link, to_frame = tree.frame(arm.ee_frame)
    eb, epose = carrier[link]
    epose = epose @ to_frame
    if eb is None:
        raise RobotError(f"{tree.source}: the end effector {arm.ee_frame!r} does not move with any chosen joint")
    _draw(elements[id(eb)], eb.link.name, epose[:3, 3])
    # a site may not share its name with a body: pinocchio would then hold two frames of that name
    site = arm.ee_frame if arm.ee_frame not in {b.link.name for b in bodies} else f"{arm.ee_frame}_ee"
    mjcf.site(elements[id(eb)], site, _tidy(epose[:3, 3]))
    return mjcf.finish(root, arm.limits, arm.q_home, site, tau_rate_max=arm.tau_rate_max)


def _draw(parent: ET.Element, name: str, to: np.ndarray) -> None:
    # drawing only (no mass, no contact): a capsule from the body origin to the next joint
    radius = 0.04
    if float(np.linalg.norm(to)) < 1e-9:
        mjcf.sphere(parent, f"{name}_to_{len(parent)}", (0.0, 0.0, 0.0), radius)
    else:
        mjcf.capsule(parent, f"{name}_to_{len(parent)}", (0.0, 0.0, 0.0), _tidy(to), radius)


def _tidy(v: np.ndarray) -> tuple[float, ...]:
    # rounding noise of the welds (1e-17 for a zero) would otherwise change the file's bytes across machines
    return tuple(0.0 if abs(x) < 1e-13 else round(float(x), 12) for x in v)


def _full(inertia: np.ndarray) -> tuple[float, ...]:
    i = (inertia + inertia.T) / 2
    return _tidy(np.array([i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]]))
