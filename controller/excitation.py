"""Controllers that make training data: seeded excitation and zero torque.

Excitation is a PD pull towards random joint targets plus a smooth random
acceleration, all scaled by M(q) so that one set of gains excites a 0.6 kg 3R
arm and the FR3 alike. Why a pull at all: pure random torques drive an arm onto
its joint stops within a second, and data at the stops (a contact the model
cannot represent) spoils a Koopman fit. Everything random comes from one
generator seeded by the scenario, and the controller advances one step per
state it answers, so in lockstep the same seed gives the same torques.

``mode: torque_noise`` keeps the targets and the noise process but drops the
state-dependent model terms: the gravity offset is g at the (gliding) target,
not at q; no Coriolis term; the PD and the noise are scaled by a constant
diagonal inertia (``constant_inertia``) instead of M(q). So in the interior of
the workspace the torque is a weak pull plus smooth random torque in Nm that
does not track g(q), C or M(q). Without gravity cancellation the arm sags onto
its stops, so near a stop (or heading there, or fast) ``_guard`` hands over to
the computed_torque form with its barrier and speed damping; on the quick 4R
data that is about a quarter of the steps.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from controller.base import Controller
from harness.contract.controllers import ControllerConfig, register_controller
from harness.model.dynamics import PinRobot, gravity, mass_matrix, nonlinear_effects, pin_robot


class ExcitationConfig(ControllerConfig):
    """Data collection: seeded smooth random torques around a PD pull towards random joint targets.

    tau = C(q, dq) dq + g(q) + M(q) (kp (q* - q) - kd dq + a(t)), a(t) a smooth random acceleration, q* a fresh
    random target every ``hold_min_s``..``hold_max_s`` inside the joint limits; the PD is scaled by
    M(q) so the same gains suit every robot; torques stay within ``torque_fraction`` of the limits.
    ``mode: torque_noise`` swaps the state-dependent terms for constants (see ``mode``); fields keep their units.
    """

    kind: Literal["excitation"] = "excitation"
    mode: Literal["computed_torque", "torque_noise"] = Field(
        "computed_torque", description="computed_torque: the formula above (the torque follows the state through "
        "g(q), C(q, dq) dq and M(q)); torque_noise: tau = g(q*) + Mbar (kp (q* - q) - kd dq + a(t)), Mbar a "
        "constant diagonal inertia (controller.excitation.constant_inertia), so in the interior the torque is a weak pull plus smooth random torque "
        "that does not follow the state; near a joint stop, heading for one, or fast, the computed_torque form "
        "(with its barrier and speed damping) takes over to keep the arm inside its limits")
    kp: float = Field(15.0, gt=0, description="pull towards the target, 1/s^2")
    kd: float = Field(6.0, gt=0, description="damping, 1/s")
    noise: float = Field(8.0, ge=0, description="std of the random acceleration, rad/s^2")
    noise_corr_s: float = Field(0.15, gt=0, description="correlation time of the random acceleration, s")
    hold_min_s: float = Field(0.5, gt=0, description="shortest time a target is held, s")
    hold_max_s: float = Field(2.0, gt=0, description="longest time a target is held, s")
    target_margin: float = Field(0.15, ge=0, lt=0.5, description="fraction of each joint range kept free at both ends")
    torque_fraction: float = Field(0.9, gt=0, le=1.0, description="torques stay within this fraction of the limits")

    @model_validator(mode="after")
    def _holds(self):
        if self.hold_max_s < self.hold_min_s:
            raise ValueError(f"hold_max_s ({self.hold_max_s}) must be >= hold_min_s ({self.hold_min_s})")
        return self


class ZeroTorqueConfig(ControllerConfig):
    """Passive data: the arm moves under gravity alone (zero joint torque)."""

    kind: Literal["zero_torque"] = "zero_torque"

# soft barrier near the joint stops: the last BARRIER_FRAC of each range pushes back
BARRIER_FRAC = 0.05
BARRIER_GAIN = 200.0  # 1/s^2 per rad of intrusion
# extra damping above this fraction of the velocity limit
SPEED_FRAC = 0.6
SPEED_DAMPING = 20.0  # 1/s
# torque_noise mode: where the model-based form takes over (see ExcitationController._guard)
GUARD_FRAC = 0.10
GUARD_LOOKAHEAD_S = 0.2
GUARD_SPEED_FRAC = 0.4


def constant_inertia(pr: PinRobot, lo: np.ndarray, hi: np.ndarray, samples: int = 256) -> np.ndarray:
    """Per joint, the mean over ``samples`` fixed random poses in [lo, hi] of 1 / (M(q)^-1)_ii, kg m^2."""
    qs = np.random.default_rng(0).uniform(lo, hi, (samples, len(lo)))
    return np.mean([1.0 / np.diag(np.linalg.inv(mass_matrix(pr, q))) for q in qs], axis=0)


@register_controller(ExcitationConfig)
class ExcitationController(Controller):
    @classmethod
    def from_config(cls, config: ExcitationConfig, robot, *, dt: float, seed: int, ref=None) -> "ExcitationController":
        return cls(config, pin_robot(robot), dt, seed)

    def __init__(self, spec: ExcitationConfig, pr: PinRobot, dt: float, seed: int) -> None:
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
        self.g_lo = self.lo + GUARD_FRAC * span
        self.g_hi = self.hi - GUARD_FRAC * span
        self.tau_lim = spec.torque_fraction * np.asarray(r.tau_max, float)
        self.n = r.nq
        self.noise = np.zeros(self.n)
        # Ornstein-Uhlenbeck: stationary std `noise`, correlation time `noise_corr_s`
        self.decay = float(np.exp(-dt / spec.noise_corr_s))
        self.kick = spec.noise * float(np.sqrt(1.0 - self.decay**2))
        self.target: np.ndarray | None = None
        self.goal: np.ndarray | None = None
        self.steps_left = 0
        # torque_noise: a constant per-joint inertia, so the gains keep their units (1/s^2, 1/s, rad/s^2): the
        # workspace mean of the effective inertia 1 / (M^-1)_ii (what joint i feels with the others free), over a
        # fixed sample. Not M at mid-range: that is the stretched-out arm's, up to 40x what a folded 4R's distal
        # joints feel, and kd times that ratio over a 10 ms step makes the damping chatter past the speed limit
        self.m_bar = constant_inertia(pr, self.lo, self.hi)

    def _new_goal(self) -> None:
        self.goal = self.rng.uniform(self.t_lo, self.t_hi)
        self.steps_left = max(1, int(round(self.rng.uniform(self.spec.hold_min_s, self.spec.hold_max_s) / self.dt)))

    def _guard(self, q: np.ndarray, dq: np.ndarray, safe: np.ndarray) -> bool:
        """torque_noise: hand over to the model-based form? Early, since gravity is not cancelled: when a joint
        is, or within GUARD_LOOKAHEAD_S at its speed will be, in the outer GUARD_FRAC of its range, or moves
        faster than GUARD_SPEED_FRAC of its limit (or any barrier / speed term acts)."""
        ahead = q + GUARD_LOOKAHEAD_S * dq
        return bool(np.any(safe) or np.any((ahead < self.g_lo) | (ahead > self.g_hi) | (q < self.g_lo) | (q > self.g_hi))
                    or np.any(np.abs(dq) > GUARD_SPEED_FRAC * self.dq_max))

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
        safe = BARRIER_GAIN * (np.maximum(self.b_lo - q, 0.0) - np.maximum(q - self.b_hi, 0.0))
        fast = np.abs(dq) > SPEED_FRAC * self.dq_max
        safe[fast] -= SPEED_DAMPING * dq[fast]
        if s.mode == "torque_noise" and not self._guard(q, dq, safe):
            tau = gravity(self.pr, self.target) + self.m_bar * acc
        else:
            # computed_torque, and torque_noise near a stop or above SPEED_FRAC of a velocity limit: with a
            # constant diagonal inertia the coupling throws a light link past its stop or its speed limit, so
            # there (and only there) the full model-based form takes over
            acc += safe
            # C(q, dq) dq as well as g(q): without it a 7R arm's centrifugal terms outrun the damping
            tau = nonlinear_effects(self.pr, q, dq) + mass_matrix(self.pr, q) @ acc
        return np.clip(tau, -self.tau_lim, self.tau_lim)


@register_controller(ZeroTorqueConfig)
class ZeroTorqueController(Controller):
    """Passive motion: the command is zero on every joint, every step."""

    @classmethod
    def from_config(cls, config: ZeroTorqueConfig, robot, *, dt: float, seed: int, ref=None) -> "ZeroTorqueController":
        return cls(robot.nq)

    def __init__(self, nq: int) -> None:
        self._zero = np.zeros(nq)

    def step(self, q: np.ndarray, dq: np.ndarray, q_ref: np.ndarray, dq_ref: np.ndarray, ddq_ref: np.ndarray,
             k: int = 0) -> np.ndarray:
        return self._zero.copy()
