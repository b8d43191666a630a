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
        # per joint, in Python floats: on 7 joints a loop over floats takes a third of the time of the ~15
        # ufunc calls the same arithmetic needs on arrays (1-2 us each), and its slow cycles are shorter too
        self._n = range(self.tau_max.shape[0])
        self._tau_max = self.tau_max.tolist()
        self._wall_lo = (self.q_min + GUARD_MARGIN_RAD).tolist()
        self._wall_hi = (self.q_max - GUARD_MARGIN_RAD).tolist()
        self._hard_lo = (self.q_min + HARD_MARGIN_RAD).tolist()
        self._hard_hi = (self.q_max - HARD_MARGIN_RAD).tolist()
        self._out = np.zeros_like(self.tau_max)

    def __call__(self, target: np.ndarray, q: np.ndarray, dq: np.ndarray,
                 robot_last: np.ndarray | None = None) -> tuple[np.ndarray, GuardReport]:
        """``robot_last``: the torque the robot reports in force (``tau_J_d``). When a write of ours
        was lost or late, the robot's last torque is not ours, so the step is bounded against both.

        Returns the guard's own output buffer and report, both overwritten by the next call."""
        rep = self.report
        guarded, hard = rep.guarded, rep.at_hard_limit
        guarded.clear()
        hard.clear()
        tau, qs, dqs = target.tolist(), q.tolist(), None
        rl = None if robot_last is None else robot_last.tolist()
        wall_lo, wall_hi, tau_max = self._wall_lo, self._wall_hi, self._tau_max
        last = self.last.tolist()  # each joint's entry is read, then overwritten with this cycle's output
        step = self.step_max
        clamped = rate_limited = False
        for j in self._n:
            t, qj = tau[j], qs[j]
            # the wall: no torque towards a joint's limit beyond what it allows inside the margin (a NaN
            # position compares false everywhere and is left to the arm's own checks, as before)
            if qj < wall_lo[j]:
                if dqs is None:
                    dqs = dq.tolist()
                v = dqs[j]
                push = GUARD_STIFFNESS * (wall_lo[j] - qj) - GUARD_DAMPING * (v if v < 0.0 else 0.0)
                if t < push:
                    t = push
                    guarded.append(j)
                if qj < self._hard_lo[j]:
                    hard.append(j)
            elif qj > wall_hi[j]:
                if dqs is None:
                    dqs = dq.tolist()
                v = dqs[j]
                push = -GUARD_STIFFNESS * (qj - wall_hi[j]) - GUARD_DAMPING * (v if v > 0.0 else 0.0)
                if t > push:
                    t = push
                    guarded.append(j)
                if qj > self._hard_hi[j]:
                    hard.append(j)
            m = tau_max[j]
            c = -m if t < -m else (m if t > m else t)
            if c != t:
                clamped = True
            a = last[j]
            if rl is None:
                lo, hi = a - step, a + step
            else:
                b = rl[j]
                lo = (a if a > b else b) - step
                hi = (a if a < b else b) + step
                if lo > hi:  # ours and the robot's more than two steps apart: stay with the robot's
                    lo = hi = b
            o = lo if c < lo else (hi if c > hi else c)
            if o != c:
                rate_limited = True
            last[j] = o
        rep.clamped, rep.rate_limited = clamped, rate_limited
        out = self._out
        out[:] = last
        self.last[:] = out
        return out, rep
