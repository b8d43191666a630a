"""Do the plant and the controller see the same arm as its source file? Checked when a file is loaded.

Three readings of one arm (two for a format no other parser reads), at a few sample states (q inside the
limits, dq and tau within half theirs):

- the source, read by a parser that is not this project's, when its format has one (harness.model.robots.
  formats): pinocchio's URDF parser (the locked joints removed with ``buildReducedModel``) or MuJoCo's MJCF
  compiler (the locked joints held, the driven rows and columns taken);
- the written MJCF in MuJoCo (the plant);
- the written MJCF in pinocchio (the controller, the IK, the metrics).

M(q), g(q) and the forward dynamics must agree to a relative 1e-6 (1e-5 for accelerations). Damping,
friction and springs are outside the comparison on purpose: they are left out of the written file (see
harness.model.robots.mjcf_source), and the comparison is of what both engines model.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin

from harness.contract.errors import RobotError
from harness.model.robots.tree import Tree, lock_value

Dynamics = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]
SAMPLES = 4
RTOL_M, RTOL_ACC = 1e-6, 1e-5
ForeignReading = Callable[[Path, Tree, tuple[str, ...]], Dynamics]  # a source file read by a parser not ours


def check_agreement(tree: Tree, foreign: tuple[str, ForeignReading] | None, written: Path, joints: tuple[str, ...],
                    q_min: np.ndarray, q_max: np.ndarray, dq_max: np.ndarray, tau_max: np.ndarray) -> None:
    """RobotError naming the joint and the two readings that differ, if they do. ``foreign``: the parser not ours
    that reads the source's format (its name, its reading), when there is one (harness.model.robots.formats)."""
    source = Path(tree.source)
    readings: dict[str, Dynamics] = {}
    if foreign is not None:
        by, reading = foreign
        readings[f"the source in {by}"] = reading(source, tree, joints)
    readings["the written MJCF in MuJoCo"] = mjcf_in_mujoco(written, None, joints)
    readings["the written MJCF in pinocchio"] = _mjcf_in_pinocchio(written, joints)
    _compare(source, readings, q_min, q_max, dq_max, tau_max, joints)


def check_written(written: Path, joints: tuple[str, ...], q_min: np.ndarray, q_max: np.ndarray, dq_max: np.ndarray,
                  tau_max: np.ndarray) -> None:
    """A file written here (a robot with a dynamics block applied) read by MuJoCo and by pinocchio."""
    readings = {"the written MJCF in MuJoCo": mjcf_in_mujoco(written, None, joints),
                "the written MJCF in pinocchio": _mjcf_in_pinocchio(written, joints)}
    _compare(written, readings, q_min, q_max, dq_max, tau_max, joints)


def _compare(source: Path, readings: dict[str, Dynamics], q_min: np.ndarray, q_max: np.ndarray, dq_max: np.ndarray,
             tau_max: np.ndarray, joints: tuple[str, ...]) -> None:
    rng = np.random.default_rng(0)
    mid, half = (q_min + q_max) / 2, np.minimum((q_max - q_min) / 2, np.pi)
    lo, hi = mid - half, mid + half
    (ref_name, ref), *others = readings.items()
    for _ in range(SAMPLES):
        q = rng.uniform(lo, hi)
        dq = rng.uniform(-0.5, 0.5) * dq_max
        tau = rng.uniform(-0.5, 0.5, len(joints)) * tau_max
        want = ref(q, dq, tau)
        for name, fn in others:
            got = fn(q, dq, tau)
            for what, a, b, rtol in zip(("M(q)", "g(q)", "forward dynamics"), want, got, (RTOL_M, RTOL_M, RTOL_ACC)):
                err = np.abs(a - b) if a.ndim == 1 else np.max(np.abs(a - b), axis=0)
                tol = rtol * (1.0 + float(np.max(np.abs(a))))
                if np.any(err > tol):
                    j = int(np.argmax(err))
                    raise RobotError(f"{source}: {ref_name} and {name} disagree on {what} at joint {joints[j]!r}: "
                                     f"{float(err[j]):.3g} apart (tolerance {tol:.3g}) at q = {np.round(q, 3).tolist()}")


def urdf_in_pinocchio(path: Path, tree: Tree, joints: tuple[str, ...]) -> Dynamics:
    """The source URDF in pinocchio's own parser, the joints not driven locked (``buildReducedModel``)."""
    try:
        full = pin.buildModelFromUrdf(str(path))
    except (RuntimeError, ValueError) as exc:
        raise RobotError(f"{path}: pinocchio cannot read it: {exc}") from None
    q_lock = pin.neutral(full)
    locked = []
    for jid in range(1, full.njoints):
        name = full.names[jid]
        if name in joints:
            continue
        locked.append(jid)
        value = lock_value(tree.link_of_joint(name))
        idx, nq = full.joints[jid].idx_q, full.joints[jid].nq
        q_lock[idx: idx + nq] = [np.cos(value), np.sin(value)] if nq == 2 else [value]
    model = pin.buildReducedModel(full, locked, q_lock) if locked else full
    return _pinocchio(model, joints)


def _mjcf_in_pinocchio(path: Path, joints: tuple[str, ...]) -> Dynamics:
    return _pinocchio(pin.buildModelFromMJCF(str(path)), joints)


def _pinocchio(model: pin.Model, joints: tuple[str, ...]) -> Dynamics:
    names = list(model.names)[1:]
    if sorted(names) != sorted(joints):
        raise RobotError(f"pinocchio sees joints {names}, expected {list(joints)}")
    ids = [model.getJointId(j) for j in joints]
    data = model.createData()
    v_of = [model.joints[i].idx_v for i in ids]

    def config(q: np.ndarray) -> np.ndarray:
        out = pin.neutral(model)
        for i, v in zip(ids, q):
            jm = model.joints[i]
            out[jm.idx_q: jm.idx_q + jm.nq] = [np.cos(v), np.sin(v)] if jm.nq == 2 else [v]
        return out

    def dyn(q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        qc, v, t = config(q), np.zeros(model.nv), np.zeros(model.nv)
        v[v_of], t[v_of] = dq, tau
        m = pin.crba(model, data, qc)
        m = np.triu(m) + np.triu(m, 1).T
        g = pin.computeGeneralizedGravity(model, data, qc)[v_of]
        acc = pin.aba(model, data, qc, v, t)[v_of]
        return m[np.ix_(v_of, v_of)], g.copy(), acc.copy()

    return dyn


def mjcf_in_mujoco(path: Path, tree: Tree | None, joints: tuple[str, ...]) -> Dynamics:
    """The driven rows of MuJoCo's dynamics, the other joints held where the importer locks them."""
    m = mujoco.MjModel.from_xml_path(str(path))
    d = mujoco.MjData(m)
    ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in joints]
    if min(ids) < 0:
        raise RobotError(f"{path}: MuJoCo does not find joints {[j for j, i in zip(joints, ids) if i < 0]}")
    qadr, vadr = m.jnt_qposadr[ids], m.jnt_dofadr[ids]
    rest = np.array(m.qpos0)
    if tree is not None:
        for j in range(m.njnt):
            name = m.joint(j).name
            if name not in joints and name in {lk.joint for lk in tree.links.values()}:
                rest[m.jnt_qposadr[j]] = lock_value(tree.link_of_joint(name))
    full = np.zeros((m.nv, m.nv))

    def dyn(q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d.qpos[:], d.qvel[:] = rest, 0.0
        d.qpos[qadr] = q
        mujoco.mj_forward(m, d)
        g = d.qfrc_bias[vadr].copy()
        d.qvel[vadr] = dq
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, full)
        msub = full[np.ix_(vadr, vadr)]
        # the locked joints are held: accelerations of the driven ones from their own block of M
        return msub, g, np.linalg.solve(msub, tau - d.qfrc_bias[vadr])

    return dyn
