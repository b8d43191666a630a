"""Controllers that make training data: seeded excitation and zero torque.

Excitation is a PD pull towards random joint targets plus a smooth random
acceleration, all scaled by M(q) so that one set of gains excites a 0.6 kg 3R
arm and the FR3 alike. Why a pull at all: pure random torques drive an arm onto
its joint stops within a second, and data at the stops (a contact the model
cannot represent) spoils a Koopman fit. Everything random comes from one
generator seeded by the scenario, and the controller advances one step per
state it answers, so in lockstep the same seed gives the same torques.
"""

from __future__ import annotations

import numpy as np

from harness.dynamics import PinRobot, mass_matrix, nonlinear_effects
from harness.scenario import Excitation

# soft barrier near the joint stops: the last BARRIER_FRAC of each range pushes back
BARRIER_FRAC = 0.05
BARRIER_GAIN = 200.0  # 1/s^2 per rad of intrusion
# extra damping above this fraction of the velocity limit
SPEED_FRAC = 0.6
SPEED_DAMPING = 20.0  # 1/s


class ExcitationController:
    def __init__(self, spec: Excitation, pr: PinRobot, dt: float, seed: int) -> None:
        r = pr.robot
        self.spec, self.pr, self.dt = spec, pr, dt
        self.rng = np.random.default_rng(seed)
        self.lo, self.hi = np.asarray(r.q_min, float), np.asarray(r.q_max, float)
        span = self.hi - self.lo
        self.t_lo = self.lo + spec.target_margin * span
        self.t_hi = self.hi - spec.target_margin * span
        self.b_lo = self.lo + BARRIER_FRAC * span
        self.b_hi = self.hi - BARRIER_FRAC * span
        self.dq_max = np.asarray(r.dq_max, float)
        self.tau_lim = spec.torque_fraction * np.asarray(r.tau_max, float)
        self.n = r.nq
        self.noise = np.zeros(self.n)
        # Ornstein-Uhlenbeck: stationary std `noise`, correlation time `noise_corr_s`
        self.decay = float(np.exp(-dt / spec.noise_corr_s))
        self.kick = spec.noise * float(np.sqrt(1.0 - self.decay**2))
        self.target: np.ndarray | None = None
        self.goal: np.ndarray | None = None
        self.steps_left = 0

    def _new_goal(self) -> None:
        self.goal = self.rng.uniform(self.t_lo, self.t_hi)
        self.steps_left = max(1, int(round(self.rng.uniform(self.spec.hold_min_s, self.spec.hold_max_s) / self.dt)))

    def step(self, q: np.ndarray, dq: np.ndarray, q_ref: np.ndarray, dq_ref: np.ndarray, ddq_ref: np.ndarray,
             k: int = 0) -> np.ndarray:
        if self.target is None:
            self.target = np.array(q, float)  # start from where the arm is: no jump at t = 0
        if self.steps_left <= 0:
            self._new_goal()
        self.steps_left -= 1
        # the target glides to the goal (first order, 0.3 s) so the PD torque has no steps
        self.target += (self.goal - self.target) * min(1.0, self.dt / 0.3)
        self.noise = self.decay * self.noise + self.kick * self.rng.standard_normal(self.n)
        s = self.spec
        acc = s.kp * (self.target - q) - s.kd * dq + self.noise
        acc += BARRIER_GAIN * (np.maximum(self.b_lo - q, 0.0) - np.maximum(q - self.b_hi, 0.0))
        fast = np.abs(dq) > SPEED_FRAC * self.dq_max
        acc[fast] -= SPEED_DAMPING * dq[fast]
        # C(q, dq) dq as well as g(q): without it a 7R arm's centrifugal terms outrun the damping
        tau = nonlinear_effects(self.pr, q, dq) + mass_matrix(self.pr, q) @ acc
        return np.clip(tau, -self.tau_lim, self.tau_lim)


class ZeroTorqueController:
    """Passive motion: the command is zero on every joint, every step."""

    def __init__(self, nq: int) -> None:
        self._zero = np.zeros(nq)

    def step(self, q: np.ndarray, dq: np.ndarray, q_ref: np.ndarray, dq_ref: np.ndarray, ddq_ref: np.ndarray,
             k: int = 0) -> np.ndarray:
        return self._zero.copy()
