"""Reading somebody's MJCF file into a `Tree`, through MuJoCo's own compiler.

MuJoCo compiles the file (includes, defaults, inertias from geoms, meshes: they must load), and the tree
is read off the compiled model, so what the harness sees is what MuJoCo would simulate. Read: bodies,
one hinge or slide joint per body, joint ranges, armature, inertials; torque limits from the actuator on
each joint (force range, or control range times gear) or the joint's actuator force range; velocity
limits, the torque-rate limit and the end-effector site from this project's ``<custom>`` fields
(harness.model.robots.mjcf) when the file has them; the home pose from a keyframe named "home".
Damping, friction loss and springs are left out (pinocchio's dynamics have none), which `hil info` says.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from harness.contract.errors import RobotError
from harness.contract.files import ROBOT_LIMIT, read_user_bytes
from harness.model.robots import mjcf
from harness.model.robots.tree import CONTINUOUS_RANGE, Limits, Link, Tree, quat_matrix, transform

WORLD = "world"


def compile_mjcf(path: Path) -> mujoco.MjModel:
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except (ValueError, FileNotFoundError) as exc:
        raise RobotError(f"{path}: MuJoCo cannot load it: {str(exc).strip().splitlines()[0]}") from None


def read_mjcf(path: Path) -> Tree:
    read_user_bytes(path, RobotError, limit=ROBOT_LIMIT, what="MJCF file")  # MuJoCo reads it by name: not a FIFO
    m = compile_mjcf(path)
    src = str(path)
    links: dict[str, Link] = {WORLD: Link(WORLD, None, None, element="the world body")}
    names = [WORLD]
    notes: list[str] = []
    effort = _efforts(m)
    dq_max = custom_numeric(m, mjcf.DQ_MAX, m.njnt, src)
    tau_max = custom_numeric(m, mjcf.TAU_MAX, m.njnt, src)
    for b in range(1, m.nbody):
        name = m.body(b).name or f"body{b}"
        where = f'body "{name}"'
        lk = Link(name, names[m.body_parentid[b]], None, element=where)
        lk.origin = transform(quat_matrix(m.body_quat[b]), m.body_pos[b])
        lk.mass = float(m.body_mass[b])
        lk.com = np.array(m.body_ipos[b])
        r = quat_matrix(m.body_iquat[b])
        lk.inertia = r @ np.diag(m.body_inertia[b]) @ r.T
        lk.has_inertial = lk.mass > 0
        n = int(m.body_jntnum[b])
        if n > 1:
            raise RobotError(f"{src}: {where} has {n} joints; the harness drives one hinge (or holds one slide) per body")
        if n == 1:
            j = int(m.body_jntadr[b])
            jname = m.joint(j).name or f"joint{j}"
            kind = int(m.jnt_type[j])
            if kind not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
                raise RobotError(f'{src}: joint "{jname}" in {where} is a {mujoco.mjtJoint(kind).name}; an arm\'s '
                                 "joints are hinges (slides are held fixed)")
            hinge = kind == int(mujoco.mjtJoint.mjJNT_HINGE)
            limited = bool(m.jnt_limited[j])
            lk.joint, lk.element = jname, f'joint "{jname}"'
            lk.kind = "prismatic" if not hinge else "revolute" if limited else "continuous"
            lk.axis, lk.axis_point = np.array(m.jnt_axis[j]), np.array(m.jnt_pos[j])
            lo, hi = m.jnt_range[j] if limited else (CONTINUOUS_RANGE if hinge else (None, None))
            lk.limits = Limits(lo, hi, None if dq_max is None else float(dq_max[j]),
                               effort.get(j) if tau_max is None else float(tau_max[j]))
            dof = int(m.jnt_dofadr[j])
            lk.armature = float(m.dof_armature[dof])
            left = [f"{k} {v:g}" for k, v in (("damping", m.dof_damping[dof]), ("frictionloss", m.dof_frictionloss[dof]),
                                              ("stiffness", m.jnt_stiffness[j])) if v != 0.0]
            if left:
                notes.append(f"{lk.element}: {', '.join(left)} left out (pinocchio's dynamics have no such term)")
        links[name] = lk
        names.append(name)
    tree = Tree(src, links, notes=notes)
    key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, mjcf.HOME_KEY)
    if key >= 0:
        qpos = m.key(key).qpos
        tree.home = {m.joint(j).name: float(qpos[m.jnt_qposadr[j]]) for j in range(m.njnt)}
    rate = custom_numeric(m, mjcf.TAU_RATE_MAX, 1, src)
    tree.tau_rate_max = None if rate is None else float(rate[0])
    tree.ee_site = custom_text(m, mjcf.EE_FRAME)
    tree.sites = {m.site(s).name: (names[m.site_bodyid[s]], transform(quat_matrix(m.site_quat[s]), m.site_pos[s]))
                  for s in range(m.nsite) if m.site(s).name}
    return tree


def _efforts(m: mujoco.MjModel) -> dict[int, float]:
    """Joint -> the largest torque an actuator on it (or the joint's own force range) allows."""
    out: dict[int, float] = {}
    for a in range(m.nu):
        if int(m.actuator_trntype[a]) != int(mujoco.mjtTrn.mjTRN_JOINT):
            continue
        j, gear = int(m.actuator_trnid[a, 0]), abs(float(m.actuator_gear[a, 0]))
        if m.actuator_forcelimited[a]:
            out[j] = float(np.max(np.abs(m.actuator_forcerange[a])))
        elif m.actuator_ctrllimited[a] and int(m.actuator_biastype[a]) == int(mujoco.mjtBias.mjBIAS_NONE):
            out[j] = float(np.max(np.abs(m.actuator_ctrlrange[a]))) * gear  # a motor: force = gear * ctrl
    for j in range(m.njnt):
        if m.jnt_actfrclimited[j]:
            out[j] = min(out.get(j, np.inf), float(np.max(np.abs(m.jnt_actfrcrange[j]))))
    return out


def custom_text(m: mujoco.MjModel, key: str) -> str | None:
    """A ``<custom><text>`` field of this project's (harness.model.robots.mjcf), or None."""
    tid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TEXT, key)
    if tid < 0:
        return None
    adr, size = m.text_adr[tid], m.text_size[tid]
    return m.text_data[adr : adr + size].rstrip(b"\0").decode()


def custom_numeric(m: mujoco.MjModel, key: str, size: int, src: str) -> np.ndarray | None:
    """A ``<custom><numeric>`` field of ``size`` values, or None; RobotError for the wrong size."""
    if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_NUMERIC, key) < 0:
        return None
    data = np.array(m.numeric(key).data, dtype=float)
    if data.shape != (size,):
        raise RobotError(f"{src}: <custom><numeric name=\"{key}\"> has {data.size} values, expected {size}")
    return data
