"""The IK that turns a path spec (harness.contract.paths) into a joint reference: figures, DLS IK, limits.

Kinds (the scenario's `path:` field, a union on `kind`):

- `hypotrochoid`, `petal`, `tricuspid`, `helix`: end-effector figures of size
  `c` (m), one loop every `period_s`, in the plane `plane` through `centre`.
  Closed forms as docs/paper.md (section 2, "Paths") records them, with w = 2 pi / period_s, in plane
  coordinates (u, v), *centred*: the usual constant offsets (-c, -3c) only
  moved the start point onto the origin, here `centre` is the figure's centre
  and the path starts at centre + (u(0), v(0)):
    hypotrochoid  u = 2c sin(wt) - c sin(4wt),  v = 2c cos(wt) - c cos(4wt)   |r| <= 3c
    petal         u = c sin(wt) + c sin(3wt),   v = c cos(wt) - c cos(3wt)    |r| <= 2c
    tricuspid     u = -2c sin(wt) + c sin(2wt), v = 2c cos(wt) + c cos(2wt)   |r| <= 3c
    helix         u = c cos(wt), v = c sin(wt), and `pitch` metres per loop along the normal
  Planes: xy = (u, v, normal) -> (x, y, z); xz -> (x, z, y); yz -> (y, z, x).
  `centre` left out means `default_centre(robot)`: the end effector at
  `robot.q_home`. Verified well inside reach and limits with the defaults
  (c = 0.05 m, period 10 s) in all three planes, tests/test_paths.py:
    serial_3r: centre (0.7219, 0, 0.1212), the EE at the home pose [0, -1.2, 1.8];
    fr3:       centre (0.3069, 0, 0.5903), the flange at the ready pose.
  Largest c that still works at those centres (10 s period): 3R hypotrochoid
  0.08 (xy, xz) / 0.15 (yz), tricuspid 0.08-0.12, petal >= 0.12; FR3
  hypotrochoid 0.10 (xy, xz) / 0.2 (yz), tricuspid 0.10-0.15, petal >= 0.15.
  The figures are moving at t = 0: start the plant at (q[0], dq[0]).
- `hold`: stay at the start pose.
- `joint_sine`: q = q_start + amp sin(2 pi freq_hz t), per joint or one value; with `ramp_s` the amplitude
  grows from 0 over that long (a quintic smoothstep: the motion starts at rest).

`joint_reference` turns any of them into joint positions, velocities and
accelerations on a given time grid. IK is damped least squares on the
end-effector position (pinocchio), warm-started point to point from the
start pose; redundant arms (more than 3 joints) resolve the redundancy by
converging, at every sample, to the pose nearest `robot.q_home` that puts the
end effector on the path. Each sample is solved to 1e-9 m and 1e-10 rad, so the
joint path is a smooth function of time and dq, ddq come from central finite
differences of it (one extra IK sample either side of the grid), accurate to
O(dt^2) and consistent with q by construction.
"""

from __future__ import annotations

import numpy as np

from harness.contract.errors import PathError
from harness.contract.paths import EEPathSpec, Helix, Hold, JointSine, PathSpec
from harness.contract.reference import JointReference
from harness.model.dynamics import PinRobot, ee_position, ee_position_jacobian, pin_robot
from harness.model.robots import Robot

__all__ = ["joint_reference", "ee_path", "default_centre", "arm_reach"]

# ---------------------------------------------------------------- figures

# (coefficient of c, harmonic k, sin|cos) terms of u and v; w = 2 pi / period
_TERMS: dict[str, tuple[tuple[tuple[float, int, str], ...], tuple[tuple[float, int, str], ...]]] = {
    "hypotrochoid": (((2, 1, "sin"), (-1, 4, "sin")), ((2, 1, "cos"), (-1, 4, "cos"))),
    "petal": (((1, 1, "sin"), (1, 3, "sin")), ((1, 1, "cos"), (-1, 3, "cos"))),
    "tricuspid": (((-2, 1, "sin"), (1, 2, "sin")), ((2, 1, "cos"), (1, 2, "cos"))),
    "helix": (((1, 1, "cos"),), ((1, 1, "sin"),)),
}
_PLANES = {"xy": (0, 1, 2), "xz": (0, 2, 1), "yz": (1, 2, 0)}  # world axes of (u, v, normal)


def _harmonics(terms, c: float, w: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p, v, a = np.zeros_like(t), np.zeros_like(t), np.zeros_like(t)
    for coef, k, trig in terms:
        kw = k * w
        s, co = np.sin(kw * t), np.cos(kw * t)
        amp = coef * c
        if trig == "sin":
            p += amp * s
            v += amp * kw * co
            a -= amp * kw * kw * s
        else:
            p += amp * co
            v -= amp * kw * s
            a -= amp * kw * kw * co
    return p, v, a


def default_centre(robot: Robot) -> np.ndarray:
    """Where figures go when a spec names no centre: the end effector at `robot.q_home`."""
    return ee_position(pin_robot(robot), robot.q_home)


def ee_path(spec: EEPathSpec, t: np.ndarray, robot: Robot | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity, acceleration (T, 3) of an end-effector figure, world frame.

    `robot` is only needed when the spec leaves `centre` to the default or sizes the figure by the reach."""
    t = np.asarray(t, dtype=float)
    if robot is None and (spec.centre is None or isinstance(spec.c, str)):
        raise ValueError("the path has no centre or a size relative to the reach: pass the robot")
    centre = default_centre(robot) if spec.centre is None else np.asarray(spec.centre, dtype=float)
    c = spec.size(arm_reach(pin_robot(robot))[1]) if isinstance(spec.c, str) else float(spec.c)
    w = 2.0 * np.pi / spec.period_s
    u_terms, v_terms = _TERMS[spec.kind]
    iu, iv, inorm = _PLANES[spec.plane]
    pos = np.tile(centre, (t.size, 1))
    vel = np.zeros((t.size, 3))
    acc = np.zeros((t.size, 3))
    for axis, terms in ((iu, u_terms), (iv, v_terms)):
        p, v, a = _harmonics(terms, c, w, t)
        pos[:, axis] += p
        vel[:, axis] = v
        acc[:, axis] = a
    if isinstance(spec, Helix):
        pos[:, inorm] += spec.pitch * t / spec.period_s
        vel[:, inorm] = spec.pitch / spec.period_s
    return pos, vel, acc


# ---------------------------------------------------------------- IK


def arm_reach(pr: PinRobot) -> tuple[np.ndarray, float]:
    """(joint 1's origin, an upper bound on the end effector's distance from it).

    The sum of the fixed distances between successive joint origins and on to
    the end effector; no pose puts the end effector farther from joint 1."""
    import pinocchio as pin

    model, data = pr.model, pr.data
    pin.forwardKinematics(model, data, pr.robot.q_home)
    pts = [data.oMi[i].translation.copy() for i in range(1, model.njoints)]
    pts.append(pin.updateFramePlacement(model, data, pr.ee_frame_id).translation.copy())
    return pts[0], float(sum(np.linalg.norm(b - a) for a, b in zip(pts, pts[1:])))


class _Ik:
    """Damped least squares on the EE position, with a posture pull for redundant arms.

    Each iteration solves  min |J dq - e|^2 + lam^2 |dq - d0|^2,  d0 = posture - q,
    i.e. dq = d0 + J^T (J J^T + lam^2 I)^-1 (e - J d0). Its fixed point has e = 0 and
    no null-space component of d0 left (up to a lam_min^2 bias of ~1e-12 m): the
    nearest-to-posture IK solution, a unique smooth function of the target. The
    damping lam^2 = lam_min^2 + |e|^2 (Levenberg-Marquardt style) is strong far
    from the target and vanishes near it, where convergence is quadratic.
    """

    LAM_MIN2 = 1e-12
    TOL_E = 1e-9  # m
    TOL_Q = 1e-10  # rad

    def __init__(self, pr: PinRobot) -> None:
        r = pr.robot
        self.pr = pr
        self.lo, self.hi = np.array(r.q_min), np.array(r.q_max)
        self.redundant = r.nq > 3
        self.posture = np.array(r.q_home)
        self._eye = np.eye(3)

    def _step(self, jac: np.ndarray, e: np.ndarray, e2: float, q: np.ndarray) -> np.ndarray:
        a = jac @ jac.T
        a += (self.LAM_MIN2 + e2) * self._eye
        if not self.redundant:
            return jac.T @ np.linalg.solve(a, e)
        d0 = self.posture - q
        return d0 + jac.T @ np.linalg.solve(a, e - jac @ d0)

    def solve(self, target: np.ndarray, q: np.ndarray, max_iter: int, max_step: float) -> tuple[np.ndarray, float, int]:
        """(q, |residual| in m, iterations)."""
        q = q.copy()
        for it in range(max_iter):
            x, jac = ee_position_jacobian(self.pr, q)
            e = target - x
            e2 = float(e @ e)
            step = self._step(jac, e, e2, q)
            # a joint on its limit that the step pushes further out is frozen and the
            # step solved again without it, rather than clipped into a stall
            blocked = ((q <= self.lo) & (step < 0)) | ((q >= self.hi) & (step > 0))
            if blocked.any():
                jac[:, blocked] = 0.0
                step = self._step(jac, e, e2, q)
                step[blocked] = 0.0
            size = float(np.sqrt(step @ step))
            if e2 < self.TOL_E**2 and size < self.TOL_Q:
                return q, np.sqrt(e2), it
            if size > max_step:
                step *= max_step / size
            q += step
            np.clip(q, self.lo, self.hi, out=q)
        x = ee_position(self.pr, q)
        return q, float(np.linalg.norm(target - x)), max_iter


def _ik_path(robot: Robot, spec: EEPathSpec, t_ext: np.ndarray, q_start: np.ndarray) -> np.ndarray:
    pr = pin_robot(robot)
    target, _, _ = ee_path(spec, t_ext, robot)
    origin, reach = arm_reach(pr)
    dist = np.linalg.norm(target - origin, axis=1)
    far = dist[1:-1] > reach  # the grid itself: the ghost samples are an implementation detail
    if far.any():
        i = int(np.argmax(far)) + 1
        raise PathError(
            f"{spec.kind} path: point {_fmt(target[i])} m at t = {t_ext[i]:.3f} s is {dist[i]:.3f} m from "
            f"{robot.name}'s first joint at {_fmt(origin)}, beyond the arm's reach of {reach:.3f} m"
        )
    ik = _Ik(pr)
    q = np.empty((t_ext.size, robot.nq))
    # the grid's first sample (index 1; index 0 is the ghost before it) from the start pose
    q[1], res, _ = ik.solve(target[1], np.clip(q_start, ik.lo, ik.hi), max_iter=500, max_step=0.2)
    if res > 1e-3:
        raise PathError(
            f"{spec.kind} path: start point {_fmt(target[1])} m at t = {t_ext[1]:.3f} s is out of reach of "
            f"{robot.name}: IK residual {res * 1e3:.1f} mm after 500 iterations from {_fmt(q_start)} rad "
            f"(reach {reach:.3f} m from {_fmt(origin)}, point at {dist[1]:.3f} m; joint limits may be in the way)"
        )
    # then the ghost sample before it, then onwards, each warm-started from its neighbour
    for i in (0, *range(2, t_ext.size)):
        # linear extrapolation: the warm start lands O(dt^2) from the answer
        guess = q[1] if i < 3 else 2.0 * q[i - 1] - q[i - 2]
        q[i], res, _ = ik.solve(target[i], guess, max_iter=50, max_step=0.05)
        if res > 1e-3:
            raise PathError(
                f"{spec.kind} path: cannot track point {_fmt(target[i])} m at t = {t_ext[i]:.3f} s on "
                f"{robot.name}: IK residual {res * 1e3:.1f} mm (reach {reach:.3f} m from {_fmt(origin)}; "
                f"joint limits may be in the way)"
            )
    return q


# ---------------------------------------------------------------- joint references


def joint_reference(
    robot: Robot, spec: PathSpec, t: np.ndarray, q_start: np.ndarray | None = None
) -> JointReference:
    """The whole reference on the time grid `t` (strictly increasing, s), from `q_start` (default q_home)."""
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size == 0 or np.any(np.diff(t) <= 0):
        raise ValueError("t must be a non-empty, strictly increasing 1-D array")
    q0 = np.array(robot.q_home if q_start is None else q_start, dtype=float)
    if q0.shape != (robot.nq,):
        raise ValueError(f"q_start has shape {q0.shape}, {robot.name} needs ({robot.nq},)")

    if isinstance(spec, Hold):
        q = np.tile(q0, (t.size, 1))
        zeros = np.zeros_like(q)
        _check_limits(robot, spec.kind, t, q, zeros)
        ee = np.tile(ee_position(pin_robot(robot), q0), (t.size, 1))
        return JointReference(t, q, zeros, zeros.copy(), ee)

    if isinstance(spec, JointSine):
        q, dq, ddq = _joint_sine(robot, spec, t, q0)
    else:
        h0 = t[1] - t[0] if t.size > 1 else 1e-2
        h1 = t[-1] - t[-2] if t.size > 1 else 1e-2
        t_ext = np.concatenate(([t[0] - h0], t, [t[-1] + h1]))
        q_ext = _ik_path(robot, spec, t_ext, q0)
        dq, ddq = _central_differences(q_ext, t_ext)
        q = q_ext[1:-1]
    _check_limits(robot, spec.kind, t, q, dq)
    if isinstance(spec, JointSine):
        pr = pin_robot(robot)
        ee = np.array([ee_position(pr, qi) for qi in q])
    else:
        ee = ee_path(spec, t, robot)[0]
    return JointReference(t, np.ascontiguousarray(q), dq, ddq, ee)


def _joint_sine(robot: Robot, spec: JointSine, t: np.ndarray, q0: np.ndarray):
    n = robot.nq
    amp, freq = np.asarray(spec.amp, dtype=float), np.asarray(spec.freq_hz, dtype=float)
    for name, v in (("amp", amp), ("freq_hz", freq)):
        if v.ndim and v.shape != (n,):
            raise PathError(f"joint_sine: {name} has {v.size} values, {robot.name} has {n} joints")
    amp, w = np.broadcast_to(amp, (n,)), 2.0 * np.pi * np.broadcast_to(freq, (n,))
    lo, hi = q0 - amp, q0 + amp
    bad = np.flatnonzero((lo < robot.q_min) | (hi > robot.q_max))
    if bad.size:
        j = int(bad[0])
        raise PathError(
            f"joint_sine: {robot.joint_names[j]} would swing over [{lo[j]:.3f}, {hi[j]:.3f}] rad, "
            f"outside its limits [{robot.q_min[j]:.3f}, {robot.q_max[j]:.3f}]"
        )
    s, c = np.sin(np.outer(t, w)), np.cos(np.outer(t, w))
    if not spec.ramp_s:
        return q0 + amp * s, amp * w * c, -amp * w * w * s
    # a quintic smoothstep e(t) on the amplitude (e, e', e'' continuous, e' = e'' = 0 at both ends): the motion
    # starts at rest, as an arm at its start pose is, so a tracker's first command answers no velocity error
    # with a torque step, and the torque has no step where the ramp ends
    r = spec.ramp_s
    x = np.clip(t / r, 0.0, 1.0)[:, None]
    e = x ** 3 * (10 - 15 * x + 6 * x ** 2)
    de = 30 * x ** 2 * (1 - x) ** 2 / r
    dde = 60 * x * (1 - x) * (1 - 2 * x) / r ** 2
    return (q0 + amp * e * s, amp * (de * s + e * w * c),
            amp * (dde * s + 2 * de * w * c - e * w * w * s))


def _central_differences(q: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """dq, ddq at the interior samples of (q, t), second order on non-uniform grids too."""
    h1 = (t[1:-1] - t[:-2])[:, None]
    h2 = (t[2:] - t[1:-1])[:, None]
    back = (q[1:-1] - q[:-2]) / h1
    fwd = (q[2:] - q[1:-1]) / h2
    dq = (h2 * back + h1 * fwd) / (h1 + h2)
    ddq = 2.0 * (fwd - back) / (h1 + h2)
    return dq, ddq


def _check_limits(robot: Robot, kind: str, t: np.ndarray, q: np.ndarray, dq: np.ndarray) -> None:
    fast = np.abs(dq) > robot.dq_max * (1 + 1e-9)
    if fast.any():
        i, j = np.argwhere(fast)[0]
        raise PathError(
            f"{kind} path: needs {abs(dq[i, j]):.3f} rad/s on {robot.joint_names[j]} at t = {t[i]:.3f} s, "
            f"over its limit {robot.dq_max[j]:.3f} rad/s (a longer period or a smaller figure?)"
        )
    outside = (q < robot.q_min) | (q > robot.q_max)
    if outside.any():
        i, j = np.argwhere(outside)[0]
        raise PathError(
            f"{kind} path: {robot.joint_names[j]} at {q[i, j]:.3f} rad at t = {t[i]:.3f} s is outside "
            f"[{robot.q_min[j]:.3f}, {robot.q_max[j]:.3f}]"
        )


def _fmt(v: np.ndarray) -> str:
    return "(" + ", ".join(f"{x:.3f}" for x in v) + ")"

