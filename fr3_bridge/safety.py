"""What stands between a wire command and ``writeOnce``: plain numpy, no robot, no transport.

Order, per 1 kHz cycle, on torques that exclude gravity (what the FCI takes):
joint-limit guard (a virtual wall near each limit), clamp to the FR3's torque
limits, then the torque-rate limit against the torque actually sent last
cycle and against the torque the robot reports in force. The rate limit comes
last because libfranka aborts the motion on a step above 1000 Nm/s; since the
last torques and the clamped target all lie inside the limits box, a step from
one towards the other stays inside it, so the output satisfies both limits.

Validation of wire commands (length, finiteness) happens before any of this
(harness.transport.endpoint): a rejected command never becomes the target.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

GUARD_MARGIN_RAD = 0.10  # the wall starts this far inside each joint limit
GUARD_STIFFNESS = 60.0  # Nm/rad of the wall, per rad of penetration into the margin
GUARD_DAMPING = 8.0  # Nm s/rad against motion towards the limit inside the margin
HARD_MARGIN_RAD = 0.02  # closer than this to a limit: the bridge stops the arm (< GUARD_MARGIN_RAD: see the guard)
RATE_SAFETY = 0.9  # use 90% of the rate limit: libfranka's own check sees filtered, quantised values


_any = np.logical_or.reduce  # ndarray.any without its Python-level wrapper


@dataclass
class GuardReport:
    """What the guard did on its latest call. The guard owns one and refills it every call (the 1 kHz loop
    allocates nothing): read it before the next call, copy what must outlive it."""

    clamped: bool = False
    rate_limited: bool = False
    guarded: list[int] = field(default_factory=list)  # joints inside the guard margin, pushed back
    at_hard_limit: list[int] = field(default_factory=list)


class TorqueGuard:
    """Turns a target FCI torque into one that is safe to write this cycle."""

    def __init__(self, tau_max: np.ndarray, tau_rate_max: float, q_min: np.ndarray, q_max: np.ndarray,
                 cycle_s: float = 1e-3) -> None:
        self.tau_max = np.asarray(tau_max, float)
        self.step_max = tau_rate_max * RATE_SAFETY * cycle_s  # Nm per cycle
        self.q_min = np.asarray(q_min, float)
        self.q_max = np.asarray(q_max, float)
        self.last = np.zeros_like(self.tau_max)  # the torque written last cycle (the FCI starts at zero)
        self.report = GuardReport()
        n = self.tau_max.shape
        self._neg_tau_max = -self.tau_max
        self._wall_lo = self.q_min + GUARD_MARGIN_RAD
        self._wall_hi = self.q_max - GUARD_MARGIN_RAD
        self._hard_lo = self.q_min + HARD_MARGIN_RAD
        self._hard_hi = self.q_max - HARD_MARGIN_RAD
        self._tau, self._clipped, self._out = np.zeros(n), np.zeros(n), np.zeros(n)
        self._lo_pen, self._hi_pen, self._lo, self._hi = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
        self._b1, self._b2 = np.zeros(n, bool), np.zeros(n, bool)

    def __call__(self, target: np.ndarray, q: np.ndarray, dq: np.ndarray,
                 robot_last: np.ndarray | None = None) -> tuple[np.ndarray, GuardReport]:
        """``robot_last``: the torque the robot reports in force (``tau_J_d``). When a write of ours
        was lost or late, the robot's last torque is not ours, so the step is bounded against both.

        Returns the guard's own output buffer and report, both overwritten by the next call."""
        rep = self.report
        rep.guarded.clear()
        rep.at_hard_limit.clear()
        tau, b1, b2 = self._tau, self._b1, self._b2
        np.copyto(tau, target)
        lo_pen = np.subtract(self._wall_lo, q, out=self._lo_pen)  # > 0: inside the lower margin
        hi_pen = np.subtract(q, self._wall_hi, out=self._hi_pen)
        # rare: only near a limit is the per-joint walk worth its cost (fmax: a NaN joint must not hide another).
        # The hard margin lies inside the guard's, so a joint at a hard limit is always in here too
        if np.fmax.reduce(lo_pen) > 0 or np.fmax.reduce(hi_pen) > 0:
            for j in range(tau.shape[0]):
                if lo_pen[j] > 0:
                    push = GUARD_STIFFNESS * lo_pen[j] - GUARD_DAMPING * min(dq[j], 0.0)
                    if tau[j] < push:
                        tau[j] = push  # no torque towards the limit beyond what the wall allows
                        rep.guarded.append(j)
                elif hi_pen[j] > 0:
                    push = -GUARD_STIFFNESS * hi_pen[j] - GUARD_DAMPING * max(dq[j], 0.0)
                    if tau[j] > push:
                        tau[j] = push
                        rep.guarded.append(j)
            np.less(q, self._hard_lo, out=b1)
            np.greater(q, self._hard_hi, out=b2)
            np.logical_or(b1, b2, out=b1)
            if _any(b1):
                rep.at_hard_limit.extend(np.flatnonzero(b1).tolist())
        # np.clip is minimum(maximum()) behind a slower Python wrapper: the two ufuncs, directly
        clipped = np.minimum(np.maximum(tau, self._neg_tau_max, out=self._clipped), self.tau_max, out=self._clipped)
        rep.clamped = bool(_any(np.not_equal(clipped, tau, out=b1)))
        lo, hi = self._lo, self._hi
        if robot_last is None:
            np.subtract(self.last, self.step_max, out=lo)
            np.add(self.last, self.step_max, out=hi)
        else:
            np.maximum(self.last, robot_last, out=lo)
            lo -= self.step_max
            np.minimum(self.last, robot_last, out=hi)
            hi += self.step_max
            if _any(np.greater(lo, hi, out=b1)):  # ours and the robot's more than two steps apart: stay with the robot's
                np.copyto(lo, robot_last, where=b1)
                np.copyto(hi, robot_last, where=b1)
        out = np.minimum(np.maximum(clipped, lo, out=self._out), hi, out=self._out)
        rep.rate_limited = bool(_any(np.not_equal(out, clipped, out=b1)))
        self.last[:] = out
        return out, rep
