"""The bridge's own motions, in FCI torques (gravity excluded): bring the arm to the run's
start pose, hold it there, and stop it with damping.

Why the bridge moves the arm itself: a real arm is wherever it was left, while
the run's reference starts at the path's IK solution. Rather than make every
scenario match the arm's pose, the bridge drives the arm there first on a slow
quintic joint trajectory (bounded speed, bounded distance), holds it until the
runner says start, and only then hands the torque to the controller. The gains
are libfranka's joint-impedance example gains.
"""

from __future__ import annotations

import numpy as np

KP = np.array([600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0])  # Nm/rad
KD = np.array([50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0])  # Nm s/rad
STOP_DAMPING = np.array([25.0, 25.0, 25.0, 25.0, 8.0, 8.0, 5.0])  # Nm s/rad for the damped stop
PEAK_SPEED = 0.4  # rad/s: the quintic's peak joint speed on the joint that moves most
MIN_MOVE_S = 1.0
SETTLE_TOL_RAD = 0.01
SETTLE_TOL_RADS = 0.02
STOPPED_RADS = 0.02  # every joint slower than this: the damped stop is over


class StartMove:
    """Quintic from ``q0`` to ``q1`` at rest, PD-tracked; then a PD hold at ``q1``."""

    def __init__(self, q0: np.ndarray, q1: np.ndarray) -> None:
        self.q0 = np.array(q0, float)
        self.q1 = np.array(q1, float)
        dist = float(np.max(np.abs(self.q1 - self.q0)))
        self.duration_s = max(MIN_MOVE_S, 1.875 * dist / PEAK_SPEED)  # 1.875: a quintic's peak/mean speed

    def desired(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        tau = min(max(t / self.duration_s, 0.0), 1.0)
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / self.duration_s
        d = self.q1 - self.q0
        return self.q0 + s * d, ds * d

    def torque(self, t: float, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        qd, dqd = self.desired(t)
        return KP * (qd - q) + KD * (dqd - dq)

    def settled(self, t: float, q: np.ndarray, dq: np.ndarray) -> bool:
        return (t >= self.duration_s and float(np.max(np.abs(q - self.q1))) < SETTLE_TOL_RAD
                and float(np.max(np.abs(dq))) < SETTLE_TOL_RADS)


def hold_torque(q_hold: np.ndarray, q: np.ndarray, dq: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``out``: written in place and returned, so that the 1 kHz loop allocates nothing."""
    if out is None:
        return KP * (q_hold - q) - KD * dq
    np.subtract(q_hold, q, out=out)
    out *= KP
    out -= np.multiply(KD, dq, out=_scratch)
    return out


def stop_torque(dq: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    if out is None:
        return -STOP_DAMPING * dq
    return np.multiply(_NEG_STOP_DAMPING, dq, out=out)


_NEG_STOP_DAMPING = -STOP_DAMPING
_scratch = np.zeros_like(KD)  # hold_torque's, used by the bridge's loop thread alone
