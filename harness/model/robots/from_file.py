"""An arm from a description file: read by its format's reader (harness.model.robots.formats), the arm chosen
in it, limits and home settled, written as MJCF.

The choices, each one overridable in the robot mapping (harness.contract.robot_file):

- ``ee_frame``: the tip of the longest hinge chain, followed down to a lone tool frame (harness.model.
  robots.tree.default_ee);
- ``joints``: the hinges from the root to the end effector; every other movable joint (gripper fingers)
  is locked at zero or the nearest end of its range;
- limits: from the file; a value it lacks is an error that says how to give it (``limits:``);
- ``q_home``: the mapping's, else the file's "home" keyframe, else the pose of greatest manipulability
  of the end effector among a fixed set of samples inside the middle half of every joint's range, where
  gravity needs at most half of each joint's torque limit. The pose a user would pick by eye sits away
  from limits and singularities; this is that, reproducibly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from harness.contract.errors import RobotError
from harness.contract.robot_file import RobotFile
from harness.model.robots import mjcf
from harness.model.robots.formats import RobotFormat, format_of
from harness.model.robots.mjcf_source import custom_text
from harness.model.robots.tree import HINGES, Arm, Tree, arm_joints, default_ee, write_mjcf

MAX_JOINTS = 64  # driven joints: an arm has 6 or 7; a chain of thousands is a generated file, not a robot
HOME_SAMPLES = 2048
HOME_SEED = 0


@dataclass(frozen=True)
class Imported:
    tree: Tree
    arm: Arm
    text: str  # the MJCF file the plant and the controller load
    format: RobotFormat
    notes: tuple[str, ...]


def read_description(path: Path) -> tuple[Tree, RobotFormat]:
    if not path.exists():
        raise RobotError(f"no robot file at {path}")
    fmt = format_of(path)
    return fmt.read(path), fmt


def import_robot(spec: RobotFile) -> Imported:
    path = Path(spec.file)
    tree, fmt = read_description(path)
    src = str(path)
    notes = list(tree.notes)

    frames = tree.frame_names()
    ee = spec.ee_frame or default_ee(tree)
    if ee not in frames:
        raise RobotError(f"{src}: ee_frame {ee!r} is not a link{' or site' if tree.sites else ''} of the file; "
                         f"some that are: {', '.join(frames[-6:])}")
    movable = tree.joint_names()
    if spec.joints is None:
        joints = arm_joints(tree, ee)
    else:
        for j in spec.joints:
            if j not in movable:
                raise RobotError(f"{src}: joints: {j!r} is not a movable joint of the file; its movable joints: "
                                 f"{', '.join(movable)}")
            if tree.link_of_joint(j).kind not in HINGES:
                raise RobotError(f"{src}: joints: {j!r} is prismatic; the harness drives hinge joints only")
        joints = [j for j in movable if j in spec.joints]  # the tree's order: the order of q
        if joints != spec.joints:
            notes.append(f"joints taken in the file's order: {', '.join(joints)}")
    for j in spec.limits:
        if j not in joints:
            raise RobotError(f"{src}: limits: {j!r} is not one of the driven joints ({', '.join(joints)})")
    if len(joints) > MAX_JOINTS:
        raise RobotError(f"{src}: {len(joints)} driven joints from the root to {ee!r}; the harness drives at most "
                         f"{MAX_JOINTS}: name the arm's joints in a robot mapping (joints: [...])")
    locked = [j for j in movable if j not in joints]
    if locked:
        notes.append(f"locked: {', '.join(locked)}")
    limits = tuple(_limits(tree, j, spec, src, fmt) for j in joints)
    name = spec.label
    rate = spec.tau_rate_max if spec.tau_rate_max is not None else tree.tau_rate_max
    arm = Arm(name, tuple(joints), limits, tuple(np.zeros(len(joints))), ee, rate)

    if spec.q_home is not None:
        if len(spec.q_home) != len(joints):
            raise RobotError(f"{src}: q_home has {len(spec.q_home)} values; the arm has {len(joints)} joints "
                             f"({', '.join(joints)})")
        home = tuple(float(v) for v in spec.q_home)
        for v, lim in zip(home, limits):
            if not lim.q_min < v < lim.q_max:
                raise RobotError(f"{src}: q_home: {v} rad is not inside {lim.name}'s limits [{lim.q_min}, {lim.q_max}]")
    elif all(j in tree.home and lim.q_min < tree.home[j] < lim.q_max for j, lim in zip(joints, limits)):
        home = tuple(tree.home[j] for j in joints)
    else:
        home = _manipulable_home(write_mjcf(tree, arm), limits, src)
        notes.append(f"q_home chosen by the harness (most manipulable sampled pose): {[round(v, 3) for v in home]}")
    arm = Arm(name, arm.joints, limits, home, ee, rate)
    return Imported(tree, arm, write_mjcf(tree, arm), fmt, tuple(notes))


def _limits(tree: Tree, joint: str, spec: RobotFile, src: str, fmt: RobotFormat) -> mjcf.JointLimits:
    lk = tree.link_of_joint(joint)
    over = spec.limits.get(joint)
    values = {"q_min": lk.limits.lower, "q_max": lk.limits.upper, "dq_max": lk.limits.velocity,
              "tau_max": lk.limits.effort}
    if over is not None:
        values.update({k: v for k, v in over.model_dump().items() if v is not None})
    what = {"q_min": "lower position limit", "q_max": "upper position limit", "dq_max": "velocity limit",
            "tau_max": "torque limit"}
    for key, v in values.items():
        if v is None or (key in ("dq_max", "tau_max") and v <= 0):
            has = "no" if v is None else "a zero"
            raise RobotError(f"{src}: {lk.element} has {has} {what[key]} ({getattr(fmt.limits, key)}): give it in "
                             f"the robot mapping as limits: {{{joint}: {{{key}: ...}}}}")
    if not values["q_min"] < values["q_max"]:
        raise RobotError(f"{src}: {lk.element}: its range [{values['q_min']}, {values['q_max']}] is empty")
    return mjcf.JointLimits(joint, **{k: float(v) for k, v in values.items()})


def _manipulable_home(text: str, limits: tuple[mjcf.JointLimits, ...], src: str) -> tuple[float, ...]:
    try:
        m = mujoco.MjModel.from_xml_string(text)
    except ValueError as exc:
        raise RobotError(f"{src}: the MJCF written from it does not load: {str(exc).strip().splitlines()[0]}") from None
    d = mujoco.MjData(m)
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, custom_text(m, mjcf.EE_FRAME))
    lo, hi = np.array([lim.q_min for lim in limits]), np.array([lim.q_max for lim in limits])
    mid, half = (lo + hi) / 2, np.minimum((hi - lo) / 4, math.pi / 2)  # a continuous joint: a half turn
    tau_max = np.array([lim.tau_max for lim in limits])
    rng = np.random.default_rng(HOME_SEED)
    samples = mid + half * rng.uniform(-1.0, 1.0, (HOME_SAMPLES, len(limits)))
    jac = np.zeros((3, m.nv))

    def score(q: np.ndarray) -> float:
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        if np.any(np.abs(d.qfrc_bias) > 0.5 * tau_max):
            return -1.0
        mujoco.mj_jacSite(m, d, jac, None, site)
        return math.sqrt(max(np.linalg.det(jac @ jac.T), 0.0))

    scores = [score(q) for q in samples]
    i = int(np.argmax(scores))
    best, best_w = samples[i].copy(), scores[i]
    if best_w < 0:
        raise RobotError(f"{src}: gravity needs over half a joint's torque limit everywhere in the middle of the "
                         "joint ranges; give q_home in the robot mapping")
    # joints the score hardly sees (a base yaw turns the whole arm) go back to the middle of their range
    for j in range(len(best)):
        trial = best.copy()
        trial[j] = mid[j]
        if score(trial) >= 0.95 * best_w:
            best = trial
    return tuple(round(float(v), 4) for v in best)
