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
HARD_MARGIN_RAD = 0.02  # closer than this to a limit: the bridge stops the arm
RATE_SAFETY = 0.9  # use 90% of the rate limit: libfranka's own check sees filtered, quantised values


@dataclass
class GuardReport:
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
        self._out = np.zeros_like(self.tau_max)

    def __call__(self, target: np.ndarray, q: np.ndarray, dq: np.ndarray,
                 robot_last: np.ndarray | None = None) -> tuple[np.ndarray, GuardReport]:
        """``robot_last``: the torque the robot reports in force (``tau_J_d``). When a write of ours
        was lost or late, the robot's last torque is not ours, so the step is bounded against both."""
        rep = GuardReport()
        tau = np.array(target, dtype=float)
        lo_pen = (self.q_min + GUARD_MARGIN_RAD) - q  # > 0: inside the lower margin
        hi_pen = q - (self.q_max - GUARD_MARGIN_RAD)
        for j in np.flatnonzero((lo_pen > 0) | (hi_pen > 0)):
            if lo_pen[j] > 0:
                push = GUARD_STIFFNESS * lo_pen[j] - GUARD_DAMPING * min(dq[j], 0.0)
                if tau[j] < push:
                    tau[j] = push  # no torque towards the limit beyond what the wall allows
                    rep.guarded.append(int(j))
            else:
                push = -GUARD_STIFFNESS * hi_pen[j] - GUARD_DAMPING * max(dq[j], 0.0)
                if tau[j] > push:
                    tau[j] = push
                    rep.guarded.append(int(j))
        rep.at_hard_limit = np.flatnonzero((q < self.q_min + HARD_MARGIN_RAD) | (q > self.q_max - HARD_MARGIN_RAD)).tolist()
        clipped = np.clip(tau, -self.tau_max, self.tau_max)
        rep.clamped = bool(np.any(clipped != tau))
        if robot_last is None:
            lo, hi = self.last - self.step_max, self.last + self.step_max
        else:
            lo = np.maximum(self.last, robot_last) - self.step_max
            hi = np.minimum(self.last, robot_last) + self.step_max
            apart = lo > hi  # ours and the robot's more than two steps apart: stay with the robot's
            lo = np.where(apart, robot_last, lo)
            hi = np.where(apart, robot_last, hi)
        np.clip(clipped, lo, hi, out=self._out)
        rep.rate_limited = bool(np.any(self._out != clipped))
        self.last[:] = self._out
        return self._out.copy(), rep
