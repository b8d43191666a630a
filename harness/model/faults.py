"""What each kind of fault does: one effect per kind, the one place every part that applies faults asks.

A fault's scenario model (harness.contract.scenario) is what a scenario says; its effect here is what that does
to each part that acts on it, each part's default being nothing:

- the arm in the sim plant (plant_sim.physics), at each physics step while it acts: the step's inputs
  (``drive``: the actuators' gain, the torque limit, dead motors, the motors' ripple, torques on the joints, a
  force at the end effector), the joints' terms of the MuJoCo model (``joint_terms``: damping, dry friction), a
  body it carries at the end effector (``body``), the transmission from motor to link (``transmit``), and the
  model made once for it (``EE_FORCE``, ``configure``);
- the measurement the plant publishes (plant_sim.sensors): a map of the measured q and dq (``sense``), a delay
  (``delay_steps``);
- the feasibility check (harness.model.feasibility): what it adds to the torque the reference needs, or takes
  from what the motors can give (``need``);
- the log's checks (harness.evaluate.checks): whether its push is constant once it acts (``steady_push``).

``fault_effects`` makes one effect per fault of a scenario; a kind without one is an error there, never a fault
that silently does nothing. An effect makes its buffers when it is made: the plant's loop allocates nothing.
The arithmetic of each part is the plant's and the check's own, in its order: a fault's numbers go through
the same operations wherever it is applied.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, ClassVar

import numpy as np

from harness.contract.scenario import (
    ActuatorFault,
    Backlash,
    CoulombFriction,
    DeadJoint,
    EncoderQuantization,
    EndEffectorForce,
    JointDamping,
    JointTorque,
    Payload,
    SensorBias,
    SensorDelay,
    SensorDrift,
    SensorNoise,
    SensorStuck,
    TorqueLimit,
    TorqueRipple,
)
from harness.model.dynamics import ee_jacobian

if TYPE_CHECKING:
    from harness.contract.reference import JointReference
    from harness.model.dynamics import PinRobot
    from harness.model.robots import Robot


# ---------------------------------------------------------------- what the parts hand an effect


@dataclass
class StepInputs:
    """One physics step's inputs that faults change, per joint (the end-effector force in the world frame).

    The plant drives the arm with live (1 + G) clamp(u, limit) + ripple on the motors, ext on the joints and
    force at the end effector (docs/faults.md); each active fault's ``drive`` adds its part to these."""

    q: np.ndarray  # the joint angles at the step's start (a view of MuJoCo's; read only)
    limit: np.ndarray  # Nm, the torque limit in force (neutral: the robot's tau_max)
    gain: np.ndarray  # 1 + G, the actuators' gain (neutral 1)
    live: np.ndarray  # 0 on a dead motor (neutral 1)
    ripple: np.ndarray  # Nm the motors add whatever they are commanded (neutral 0)
    ext: np.ndarray  # Nm on the joints from outside the motors (neutral 0)
    force: np.ndarray  # N at the end effector, world frame (neutral 0)

    @classmethod
    def make(cls, q: np.ndarray) -> StepInputs:
        nq = len(q)
        return cls(q, np.zeros(nq), np.ones(nq), np.ones(nq), np.zeros(nq), np.zeros(nq), np.zeros(3))

    def neutral(self, tau_max: np.ndarray) -> None:
        """Back to no fault acting."""
        self.limit[:] = tau_max
        self.gain[:] = 1.0
        self.live[:] = 1.0
        self.ext[:] = 0.0
        self.force[:] = 0.0
        self.ripple[:] = 0.0


@dataclass
class JointTerms:
    """The MuJoCo model's own joint terms, per joint (views of its arrays), put back to the loaded model's before
    the active faults add theirs at each step."""

    damping: np.ndarray  # Nm s/rad, dof_damping
    frictionloss: np.ndarray  # Nm, dof_frictionloss


@dataclass(frozen=True)
class Body:
    """A rigid body fixed to the end effector, in the end-effector frame."""

    mass: float  # kg
    com: np.ndarray  # m, its centre of mass
    inertia: np.ndarray  # kg m^2, principal moments about the COM along the frame's axes


@dataclass
class NeedTerms:
    """Along the reference, at each of its T instants (rows), per joint: what the feasibility check sums.

    The command a perfect tracker needs is (tau - ext) / (live gain), within limit (harness.model.feasibility);
    ``on`` and ``scale`` (T, 1) of ``need`` are where a fault acts and its profile's factor there."""

    ref: JointReference
    pr: PinRobot
    tau: np.ndarray  # Nm the arm must get: the inverse dynamics (payloads included), plus the friction added
    ext: np.ndarray  # Nm that reach the joints without the motors' command (loads, the motors' ripple)
    gain: np.ndarray  # 1 + G, the actuators' gain
    live: np.ndarray  # 0 on a dead motor
    limit: np.ndarray  # Nm, the torque limit in force


def per_joint(v: Any, nq: int, dtype: type = float) -> np.ndarray:
    """A scenario's per-joint value (one for every joint, or one per joint) as nq of them."""
    return np.broadcast_to(np.asarray(v, dtype), (nq,)).copy()


# ---------------------------------------------------------------- the effect of one fault


class Effect:
    """What one fault does to each part; a part the kind does not act in is left as it is (the defaults).

    Made once per fault of a run (``fault_effects``) with its arrays; those that keep state across steps (a
    backlash's gap, a stuck sensor's values) keep it per fault."""

    SPEC: ClassVar[type]  # the scenario model it is the effect of (set by ``effect_of``)
    STEADY: ClassVar[bool] = False  # with a constant profile it gives every physics step the same inputs for
    # one command (its push does not depend on the arm's state, or MuJoCo computes that dependence itself), so
    # the plant may make such steps in one MuJoCo call (plant_sim.physics.ArmPhysics.steady)
    EE_FORCE: ClassVar[bool] = False  # it drives StepInputs.force: the MuJoCo model needs its end-effector actuators
    CONSTANT_PUSH: ClassVar[bool] = False  # its lumped push on the arm is constant once it acts (a disturbance
    # observer's estimate settles to a value, not onto a moving average: harness.evaluate.checks)
    body: Body | None = None  # a body it puts on the end effector while it acts
    delay_steps: int = 0  # physics steps the measurement lags while it acts

    def __init__(self, spec: Any, robot: Robot, physics_rate_hz: float) -> None:
        self.spec = spec
        self.nq = robot.nq

    def acts_in(self, part: str) -> bool:
        """Whether the kind has a ``part`` of its own (drive, joint_terms, transmit, sense, configure, need)."""
        return getattr(type(self), part) is not getattr(Effect, part)

    # -- the arm (plant_sim.physics)
    def configure(self, model: Any, dt: float) -> None:
        """Once, on the plant's MuJoCo model, before the run."""

    def drive(self, x: StepInputs, t: float, fired: float | None) -> None:
        """Add its part to the step's inputs; at plant time ``t``, while it acts (``fired``: when its condition
        onset held, for ``spec.strength``)."""

    def joint_terms(self, x: JointTerms, t: float, fired: float | None) -> None:
        """Add its part to the model's joint terms, while it acts."""

    def transmit(self, applied: np.ndarray, qacc: np.ndarray, h: float, t: float, fired: float | None) -> None:
        """Change in place what the motors deliver to the links (``applied``), every step, acting or not;
        ``qacc`` the links' acceleration of the last step, ``h`` the model's physics step."""

    # -- the measurement (plant_sim.sensors)
    def sense(self, q: np.ndarray, dq: np.ndarray, t_s: float, fired: float | None, s: float,
              rng: np.random.Generator) -> None:
        """Map the measured q and dq in place while it acts (``s``: its strength at ``t_s``; ``rng``: the
        measurement's noise stream)."""

    def rest(self) -> None:
        """It does not act at this measurement."""

    # -- the feasibility check (harness.model.feasibility)
    def need(self, n: NeedTerms, on: np.ndarray, scale: np.ndarray) -> None:
        """Add its part along the reference: ``on`` (T,) where it acts, ``scale`` (T, 1) its strength."""


EFFECTS: dict[str, type[Effect]] = {}  # by the scenario model's kind


def effect_of(spec: type) -> Callable[[type[Effect]], type[Effect]]:
    """Register the decorated class as the effect of the scenario model ``spec``."""
    kind = spec.model_fields["kind"].default

    def register(cls: type[Effect]) -> type[Effect]:
        if kind in EFFECTS:
            raise ValueError(f"fault kind {kind!r} has two effects: {EFFECTS[kind].__name__} and {cls.__name__}")
        cls.SPEC = spec
        EFFECTS[kind] = cls
        return cls

    return register


def fault_effects(disturbances: list, robot: Robot, physics_rate_hz: float) -> list[Effect]:
    """One effect per disturbance, in the scenario's order; LookupError for a kind that has none."""
    out = []
    for i, d in enumerate(disturbances):
        cls = EFFECTS.get(getattr(d, "kind", None))
        if cls is None or not isinstance(d, cls.SPEC):
            raise LookupError(f"disturbances.{i}: kind {getattr(d, 'kind', None)!r} ({type(d).__name__}) has no "
                              f"effect in harness.model.faults: every kind of the scenario's disturbances needs one")
        out.append(cls(d, robot, physics_rate_hz))
    return out


def steady_push(kind: str) -> bool:
    """Whether a fault of ``kind`` (a log's onset event names it) pushes the arm the same once it acts; False
    for a kind not known here (a log from elsewhere is judged, not trusted)."""
    cls = EFFECTS.get(kind)
    return cls is not None and cls.CONSTANT_PUSH


# ---------------------------------------------------------------- on the arm


@effect_of(ActuatorFault)
class ActuatorGain(Effect):
    """G += gain x strength: the actuators deliver (1 + G) of the clamped command."""

    STEADY = True

    def __init__(self, spec: ActuatorFault, robot: Robot, physics_rate_hz: float) -> None:
        super().__init__(spec, robot, physics_rate_hz)
        self.gain = per_joint(spec.gain, robot.nq)
        self._tmp = np.zeros(robot.nq)

    def drive(self, x: StepInputs, t: float, fired: float | None) -> None:
        np.multiply(self.gain, self.spec.strength(t, fired), out=self._tmp)
        x.gain += self._tmp

    def need(self, n: NeedTerms, on: np.ndarray, scale: np.ndarray) -> None:
        n.gain += scale * self.gain


@effect_of(TorqueLimit)
class LowerLimit(Effect):
    """The limit in force is the smaller of the one before and ``tau_max``."""

    STEADY = True

    def __init__(self, spec: TorqueLimit, robot: Robot, physics_rate_hz: float) -> None:
        super().__init__(spec, robot, physics_rate_hz)
        self.tau_max = per_joint(spec.tau_max, robot.nq)

    def drive(self, x: StepInputs, t: float, fired: float | None) -> None:
        np.minimum(x.limit, self.tau_max, out=x.limit)

    def need(self, n: NeedTerms, on: np.ndarray, scale: np.ndarray) -> None:
        n.limit[on] = np.minimum(n.limit[on], self.tau_max)


@effect_of(DeadJoint)
class DeadMotors(Effect):
    """live = 0 on the listed joints."""

    STEADY = True

    def __init__(self, spec: DeadJoint, robot: Robot, physics_rate_hz: float) -> None:
        super().__init__(spec, robot, physics_rate_hz)
        self.joints = np.asarray(spec.joints, dtype=int)

    def drive(self, x: StepInputs, t: float, fired: float | None) -> None:
        x.live[self.joints] = 0.0

    def need(self, n: NeedTerms, on: np.ndarray, scale: np.ndarray) -> None:
        n.live[np.ix_(on, self.joints)] = 0.0


@effect_of(TorqueRipple)
class Ripple(Effect):
    """The motors add amplitude sin(cycles q + phase) x strength, at the angle at the step's start."""

    def __init__(self, spec: TorqueRipple, robot: Robot, physics_rate_hz: float) -> None:
        super().__init__(spec, robot, physics_rate_hz)
        nq = robot.nq
        self.amplitude, self.cycles, self.phase = (per_joint(v, nq) for v in
                                                   (spec.amplitude, spec.cycles_per_rev, spec.phase_rad))
        self._tmp = np.zeros(nq)

    def drive(self, x: StepInputs, t: float, fired: float | None) -> None:
        np.multiply(self.cycles, x.q, out=self._tmp)
        self._tmp += self.phase
        np.sin(self._tmp, out=self._tmp)
        self._tmp *= self.amplitude
        self._tmp *= self.spec.strength(t, fired)
        x.ripple += self._tmp

    def need(self, n: NeedTerms, on: np.ndarray, scale: np.ndarray) -> None:
        # at the reference's angles: what a perfect tracker meets
        n.ext += scale * self.amplitude * np.sin(self.cycles * n.ref.q + self.phase)


@effect_of(JointTorque)
class JointLoad(Effect):
    """ext += torque x strength on each joint."""

    STEADY = True
    CONSTANT_PUSH = True

    def __init__(self, spec: JointTorque, robot: Robot, physics_rate_hz: float) -> None:
        super().__init__(spec, robot, physics_rate_hz)
        self.torque = spec.torques(np.asarray(robot.tau_max, float))
        self._tmp = np.zeros(robot.nq)

    def drive(self, x: StepInputs, t: float, fired: float | None) -> None:
        np.multiply(self.torque, self.spec.strength(t, fired), out=self._tmp)
        x.ext += self._tmp

    def need(self, n: NeedTerms, on: np.ndarray, scale: np.ndarray) -> None:
        n.ext += scale * self.torque


@effect_of(EndEffectorForce)
class EndEffectorPush(Effect):
    """force += F x strength at the end-effector point (MuJoCo applies J(q)^T F at each step's own q)."""

    STEADY = True
    EE_FORCE = True

    def __init__(self, spec: EndEffectorForce, robot: Robot, physics_rate_hz: float) -> None:
        super().__init__(spec, robot, physics_rate_hz)
        self.force = np.asarray(spec.force, float)
        self._f3 = np.zeros(3)

    def drive(self, x: StepInputs, t: float, fired: float | None) -> None:
        np.multiply(self.force, self.spec.strength(t, fired), out=self._f3)
        x.force += self._f3

    def need(self, n: NeedTerms, on: np.ndarray, scale: np.ndarray) -> None:
        for k in np.flatnonzero(on):  # J at the reference pose
            n.ext[k] += scale[k, 0] * (self.force @ ee_jacobian(n.pr, n.ref.q[k]))


@effect_of(Payload)
class CarriedBody(Effect):
    """A body on the end effector: the plant's model and the check's inverse dynamics carry it."""

    STEADY = True

    def __init__(self, spec: Payload, robot: Robot, physics_rate_hz: float) -> None:
        super().__init__(spec, robot, physics_rate_hz)
        self.body = Body(spec.mass, np.asarray(spec.com, float), np.asarray(spec.inertia, float))


@effect_of(JointDamping)
class ViscousFriction(Effect):
    """The joints' damping += damping x strength (MuJoCo's, implicit in its integrator)."""

    STEADY = True

    def __init__(self, spec: JointDamping, robot: Robot, physics_rate_hz: float) -> None:
        super().__init__(spec, robot, physics_rate_hz)
        self.damping = per_joint(spec.damping, robot.nq)
        self._tmp = np.zeros(robot.nq)

    def joint_terms(self, x: JointTerms, t: float, fired: float | None) -> None:
        np.multiply(self.damping, self.spec.strength(t, fired), out=self._tmp)
        x.damping += self._tmp

    def need(self, n: NeedTerms, on: np.ndarray, scale: np.ndarray) -> None:
        n.tau += scale * self.damping * n.ref.dq


@effect_of(CoulombFriction)
class DryFriction(Effect):
    """The joints' frictionloss += torque x strength; a strength below zero is none (friction cannot push)."""

    STEADY = True

    def __init__(self, spec: CoulombFriction, robot: Robot, physics_rate_hz: float) -> None:
        super().__init__(spec, robot, physics_rate_hz)
        self.torque = per_joint(spec.torque, robot.nq)
        self._tmp = np.zeros(robot.nq)

    def configure(self, model: Any, dt: float) -> None:
        # frictionloss is a soft constraint: at rest it lets a joint creep under a load below the friction.
        # MuJoCo's stiffest stable setting (time constant 2 dt) and a 0.99 impedance make the creep ~1e-3
        # rad/s, a stick; while sliding the force is exactly the friction whatever these are
        model.dof_solref[: self.nq, 0] = 2 * dt
        model.dof_solimp[: self.nq, :2] = 0.99

    def joint_terms(self, x: JointTerms, t: float, fired: float | None) -> None:
        np.multiply(self.torque, max(self.spec.strength(t, fired), 0.0), out=self._tmp)
        x.frictionloss += self._tmp

    def need(self, n: NeedTerms, on: np.ndarray, scale: np.ndarray) -> None:
        # F sign(dq_ref): at rest none, since friction then holds the arm rather than loads it
        n.tau += np.maximum(scale, 0.0) * self.torque * np.sign(n.ref.dq)


@effect_of(Backlash)
class GearPlay(Effect):
    """The motors' torque through the play: zero while a motor crosses its gap (docs/faults.md). The need is
    left alone: crossing the gap at a torque reversal costs time, not torque."""

    def __init__(self, spec: Backlash, robot: Robot, physics_rate_hz: float) -> None:
        super().__init__(spec, robot, physics_rate_hz)
        nq = robot.nq
        self.width, self.inertia = per_joint(spec.width_rad, nq), per_joint(spec.motor_inertia, nq)
        # per joint the gap's position (motor less link, at the joint), the motor's speed relative to the link,
        # and the side its teeth touch (+1, -1; 0: in the gap)
        self._gap, self._slip, self._side = np.zeros(nq), np.zeros(nq), np.zeros(nq)
        self._playing = False

    def transmit(self, applied: np.ndarray, qacc: np.ndarray, h: float, t: float, fired: float | None) -> None:
        if not self.spec.active(t, fired):
            self._playing = False
            return
        width, inertia = self.width, self.inertia
        if not self._playing:  # at the onset the teeth touch on the side the motor pushes
            self._playing = True
            for j in range(self.nq):
                self._side[j] = math.copysign(1.0, applied[j]) if applied[j] != 0.0 else 0.0
                self._gap[j] = self._side[j] * width[j] / 2
                self._slip[j] = 0.0
        for j in range(self.nq):
            u, half, side = float(applied[j]), width[j] / 2, self._side[j]
            if half == 0.0 or side * u > 0.0:
                continue  # no play, or pushed into the teeth it touches: the torque passes
            # in the gap the motor's torque turns its rotor alone, against the link's motion (its acceleration
            # of the last step: semi-implicit)
            s = self._slip[j] + (u / inertia[j] - qacc[j]) * h
            g = self._gap[j] + s * h
            side = 0.0
            if abs(g) >= half:  # the teeth meet: an inelastic contact, the motor at the link's speed
                g, s, side = math.copysign(half, g), 0.0, math.copysign(1.0, g)
            self._gap[j], self._slip[j], self._side[j] = g, s, side
            applied[j] = 0.0


# ---------------------------------------------------------------- on the measurement (in the list's order)


@effect_of(SensorNoise)
class Noise(Effect):
    """q += N(0, 1) q_std strength, then dq likewise, from the measurement's own stream."""

    def __init__(self, spec: SensorNoise, robot: Robot, physics_rate_hz: float) -> None:
        super().__init__(spec, robot, physics_rate_hz)
        self.q_std, self.dq_std = per_joint(spec.q_std, robot.nq), per_joint(spec.dq_std, robot.nq)
        self._tmp = np.zeros(robot.nq)

    def sense(self, q: np.ndarray, dq: np.ndarray, t_s: float, fired: float | None, s: float,
              rng: np.random.Generator) -> None:
        for v, std in ((q, self.q_std), (dq, self.dq_std)):
            rng.standard_normal(out=self._tmp)
            self._tmp *= std
            self._tmp *= s
            v += self._tmp


@effect_of(SensorBias)
class Bias(Effect):
    """q += b_q strength, dq += b_dq strength."""

    def __init__(self, spec: SensorBias, robot: Robot, physics_rate_hz: float) -> None:
        super().__init__(spec, robot, physics_rate_hz)
        self.q, self.dq = per_joint(spec.q, robot.nq), per_joint(spec.dq, robot.nq)
        self._tmp = np.zeros(robot.nq)

    def sense(self, q: np.ndarray, dq: np.ndarray, t_s: float, fired: float | None, s: float,
              rng: np.random.Generator) -> None:
        for v, b in ((q, self.q), (dq, self.dq)):
            np.multiply(b, s, out=self._tmp)
            v += self._tmp


@effect_of(SensorDrift)
class Drift(Effect):
    """q += q_rate (t - onset) strength, dq likewise."""

    def __init__(self, spec: SensorDrift, robot: Robot, physics_rate_hz: float) -> None:
        super().__init__(spec, robot, physics_rate_hz)
        self.q_rate, self.dq_rate = per_joint(spec.q_rate, robot.nq), per_joint(spec.dq_rate, robot.nq)
        self._tmp = np.zeros(robot.nq)

    def sense(self, q: np.ndarray, dq: np.ndarray, t_s: float, fired: float | None, s: float,
              rng: np.random.Generator) -> None:
        for v, rate in ((q, self.q_rate), (dq, self.dq_rate)):
            np.multiply(rate, t_s - self.spec.onset(fired), out=self._tmp)
            self._tmp *= s
            v += self._tmp


@effect_of(SensorStuck)
class Stuck(Effect):
    """The listed joints' q and dq held at their measured values at the onset (of each time it acts)."""

    def __init__(self, spec: SensorStuck, robot: Robot, physics_rate_hz: float) -> None:
        super().__init__(spec, robot, physics_rate_hz)
        self.joints = np.asarray(spec.joints, dtype=int)
        self._q, self._dq = np.zeros(len(self.joints)), np.zeros(len(self.joints))
        self._holding = False

    def sense(self, q: np.ndarray, dq: np.ndarray, t_s: float, fired: float | None, s: float,
              rng: np.random.Generator) -> None:
        if not self._holding:
            np.take(q, self.joints, out=self._q)
            np.take(dq, self.joints, out=self._dq)
            self._holding = True
        q[self.joints] = self._q
        dq[self.joints] = self._dq

    def rest(self) -> None:
        self._holding = False


@effect_of(EncoderQuantization)
class Quantization(Effect):
    """q = round(q / step) step, step = 2 pi / counts_per_rev; dq as it is."""

    def __init__(self, spec: EncoderQuantization, robot: Robot, physics_rate_hz: float) -> None:
        super().__init__(spec, robot, physics_rate_hz)
        self.step = 2 * np.pi / spec.counts_per_rev

    def sense(self, q: np.ndarray, dq: np.ndarray, t_s: float, fired: float | None, s: float,
              rng: np.random.Generator) -> None:
        np.divide(q, self.step, out=q)
        np.round(q, out=q)
        q *= self.step


@effect_of(SensorDelay)
class Delay(Effect):
    """The measurement is the true state of ``delay_steps`` physics steps ago (plant_sim.sensors keeps them)."""

    def __init__(self, spec: SensorDelay, robot: Robot, physics_rate_hz: float) -> None:
        super().__init__(spec, robot, physics_rate_hz)
        self.delay_steps = round(spec.delay_s * physics_rate_hz)
