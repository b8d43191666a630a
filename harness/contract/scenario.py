"""Scenario files: the schema, and loading with errors that name file, field and reason.

A scenario is everything a run needs: which robot and plant, which clock, how
long, the controller and its options, the path, the disturbances, the injected
timing jitter and the checks the run must pass. Plant and controller processes
both load the same file, so there is one source of truth per run.

The schema needs no robot model: fields whose validity depends on the arm (the
robot's name, per-joint values, the initial pose within the limits) are checked
when the caller hands ``parse_scenario``/``load_scenario`` a robot catalogue
(``robots=harness.model.robots.load_robot``), as every harness entry point does.
The controller section is validated by the registered kind's own config
(harness.contract.controllers).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Callable, ClassVar, Literal, Protocol, Union

import numpy as np
from pydantic import Field, SerializeAsAny, ValidationError, ValidationInfo, field_validator, model_validator

from harness.contract.controllers import (
    DEFAULT_KIND,
    ControllerConfig,
    ExternalController,
    registration,
    validate_controller,
)
from harness.contract.criteria import FAILURE, SUCCESS, Criterion, earliest_judged
from harness.contract.errors import ScenarioError
from harness.contract.files import parse_yaml, read_user_text
from harness.contract.paths import PathSpec
from harness.contract.percent import Percent, check_share, share_of
from harness.contract.plants import PLANTS
from harness.contract.robot_file import RobotFile, RobotSpec, anchor_robot, robot_label
from harness.contract.strict import MAX_WAIT_MS, MAX_WAIT_S, Strict
from harness.contract.vocabulary import Clock

# ---------------------------------------------------------------- disturbances

PerJoint = float | list[float]  # one value for every joint, or one per joint


def _within(v, lo: float, hi: float, what: str):
    """A per-joint field's check: every value in [lo, hi]."""
    if any(not lo <= x <= hi for x in np.atleast_1d(v)):
        raise ValueError(f"{what} must be {'>= ' + format(lo, 'g') if hi == np.inf else f'within [{lo:g}, {hi:g}]'}")
    return v


class Constant(Strict):
    """Full strength for as long as the disturbance acts."""

    kind: Literal["constant"] = "constant"

    def value(self, tau: float) -> float:
        return 1.0


class Ramp(Strict):
    """From 0 at the onset to full strength after ``rise_s``, then held."""

    kind: Literal["ramp"] = "ramp"
    rise_s: float = Field(..., gt=0)

    def value(self, tau: float) -> float:
        return min(1.0, tau / self.rise_s)


class Sine(Strict):
    """sin(2 pi tau / period_s + phase): full strength each way, tau the time since the onset."""

    kind: Literal["sine"] = "sine"
    period_s: float = Field(..., gt=0)
    phase_rad: float = 0.0

    def value(self, tau: float) -> float:
        return float(np.sin(2 * np.pi * tau / self.period_s + self.phase_rad))


class Impulse(Strict):
    """Full strength for ``width_s`` after the onset, nothing after."""

    kind: Literal["impulse"] = "impulse"
    width_s: float = Field(..., gt=0)

    def value(self, tau: float) -> float:
        return 1.0 if tau < self.width_s else 0.0


class Piecewise(Strict):
    """Straight lines through ``points`` [[tau, strength], ...] (tau from the onset, increasing), held after."""

    kind: Literal["piecewise"] = "piecewise"
    points: list[tuple[float, float]] = Field(..., min_length=1)

    @field_validator("points")
    @classmethod
    def _increasing(cls, v):
        if any(b[0] <= a[0] for a, b in zip(v, v[1:])) or v[0][0] < 0:
            raise ValueError("the points' times must start at >= 0 and increase")
        return v

    def value(self, tau: float) -> float:
        ts, vs = zip(*self.points)
        return float(np.interp(tau, ts, vs))


Profile = Annotated[Union[Constant, Ramp, Sine, Impulse, Piecewise], Field(discriminator="kind")]


class EeNear(Strict):
    """The end effector passes within ``within_m`` of ``point``."""

    kind: Literal["ee_near"] = "ee_near"
    point: tuple[float, float, float] = Field(..., description="m, world frame")
    within_m: float = Field(..., gt=0, description="m, the distance from the point that counts as passing it")


class JointSpeed(Strict):
    """A joint moves faster than ``above_rad_s``, either way."""

    kind: Literal["joint_speed"] = "joint_speed"
    joint: int = Field(..., ge=0, description="joint index, 0-based")
    above_rad_s: float = Field(..., ge=0, description="rad/s, the speed |dq| must exceed")


Condition = Annotated[Union[EeNear, JointSpeed], Field(discriminator="kind")]


ONSET_TOLERANCE_S = 1e-12  # a disturbance acts from this much before its onset: the ns clock's rounding


class _Disturbance(Strict):
    onset_s: float = Field(0.0, ge=0, le=MAX_WAIT_S, description="s, the time the disturbance starts acting; with onset_when, the "
                           "time from which the condition is watched")
    end_s: float | None = Field(None, gt=0, le=MAX_WAIT_S, description="s, the time it stops (default: never); for time onsets")
    onset_when: Condition | None = Field(None, description="start instead when this first holds on the arm's true "
                                         "state (the plant checks each physics step): ee_near or joint_speed")
    duration_s: float | None = Field(None, gt=0, le=MAX_WAIT_S, description="s, with onset_when: how long it acts from the moment "
                                     "the condition held (default: to the end of the run)")
    profile: Profile = Field(Constant(), description="its strength over time (docs/faults.md): constant, ramp, "
                             "sine, impulse or piecewise")
    SCALABLE: ClassVar[bool] = False  # whether a strength other than full means anything for this kind

    @model_validator(mode="after")
    def _window(self):
        if self.onset_when is None and self.duration_s is not None:
            raise ValueError("duration_s is for onset_when (a condition's start is not known in advance); a time "
                             "onset ends at end_s")
        if self.onset_when is not None and self.end_s is not None:
            raise ValueError("end_s is for time onsets: with onset_when, say how long it acts with duration_s")
        if self.end_s is not None and self.end_s <= self.onset_s:
            raise ValueError(f"end_s ({self.end_s}) must be after onset_s ({self.onset_s})")
        if not self.SCALABLE and not isinstance(self.profile, Constant):
            raise ValueError(f"a {getattr(self, 'kind', 'disturbance')} is on or off: only the constant profile")
        return self

    def onset(self, fired_s: float | None = None) -> float | None:
        """When it starts: onset_s; with onset_when, ``fired_s``, the time its condition first held (None: not
        yet, so not acting). The spec is frozen: who watches the condition keeps that time."""
        return self.onset_s if self.onset_when is None else fired_s

    def window(self, fired_s: float | None = None) -> tuple[float | None, float | None]:
        """(start, end) of the time it acts, plant s: None for a start not yet known (a condition that has not
        held) or an end that never comes."""
        start = self.onset(fired_s)
        if start is None:
            return None, None
        end = self.end_s if self.onset_when is None else None if self.duration_s is None else start + self.duration_s
        return start, end

    def active(self, t: float, fired_s: float | None = None) -> bool:
        """Whether it acts at plant time ``t`` (the ns clock's rounding tolerated at the onset)."""
        start, end = self.window(fired_s)
        return start is not None and t >= start - ONSET_TOLERANCE_S and (end is None or t < end)

    def strength(self, t: float, fired_s: float | None = None) -> float:
        """The factor its magnitude is scaled by at ``t``: 0 outside its window, the profile's value inside,
        counted from the onset."""
        return self.profile.value(t - self.onset(fired_s)) if self.active(t, fired_s) else 0.0


class ActuatorFault(_Disturbance):
    """d1: the actuators deliver (1 + gain) u; one gain for every joint or one per joint; the paper uses -0.6."""

    SCALABLE: ClassVar[bool] = True

    kind: Literal["actuator_fault"] = "actuator_fault"
    gain: float | list[float] = -0.6

    _gain = field_validator("gain")(lambda v: _within(v, -1.0, 1.0, "gain (-1: no torque at all)"))


class TorqueLimit(_Disturbance):
    """The actuators' torque limits drop to ``tau_max`` (Nm, per joint) where that is below the robot's."""

    kind: Literal["torque_limit"] = "torque_limit"
    tau_max: float | list[float] = Field(..., description="Nm")

    _tau_max = field_validator("tau_max")(lambda v: _within(v, 0.0, np.inf, "tau_max"))


class DeadJoint(_Disturbance):
    """The listed joints' motors produce no torque: the joints swing free under gravity and the loads."""

    kind: Literal["dead_joint"] = "dead_joint"
    joints: list[int] = Field(..., min_length=1, description="joint indices, 0-based")


class TorqueRipple(_Disturbance):
    """Cogging: each motor adds amplitude sin(cycles_per_rev q + phase_rad), periodic in its joint's angle q,
    to whatever it delivers (also when commanded nothing, and on a dead joint: it is magnetic)."""

    SCALABLE: ClassVar[bool] = True

    kind: Literal["torque_ripple"] = "torque_ripple"
    amplitude: PerJoint = Field(..., description="Nm, per joint")
    cycles_per_rev: int | list[int] = Field(..., description="ripple periods per revolution of the joint, per joint")
    phase_rad: PerJoint = Field(0.0, description="rad of ripple phase at q = 0, per joint")

    _amplitude = field_validator("amplitude")(lambda v: _within(v, 0.0, np.inf, "amplitude"))
    _cycles = field_validator("cycles_per_rev")(lambda v: _within(v, 1, np.inf, "cycles_per_rev"))


class CoulombFriction(_Disturbance):
    """Dry friction in the joints from the onset: a torque up to ``torque`` (Nm, per joint) against the motion,
    exactly that while a joint slides; at rest it holds the joint against any smaller load (MuJoCo's
    joint frictionloss, a soft constraint)."""

    SCALABLE: ClassVar[bool] = True

    kind: Literal["coulomb_friction"] = "coulomb_friction"
    torque: PerJoint = Field(..., description="Nm, per joint: the friction torque while sliding")

    _torque = field_validator("torque")(lambda v: _within(v, 0.0, np.inf, "a friction torque"))


class Backlash(_Disturbance):
    """Play in each transmission: the motor turns through a dead band of ``width_rad`` before its gear's teeth
    meet the link's, and drives the link only while they touch and it pushes into them."""

    kind: Literal["backlash"] = "backlash"
    width_rad: PerJoint = Field(..., description="rad at the joint, the play end to end, per joint (0: none)")
    motor_inertia: PerJoint = Field(0.01, description="kg m^2, the rotor's inertia reflected to the joint, per "
                                    "joint: what the motor torque accelerates alone across the gap")

    _width = field_validator("width_rad")(lambda v: _within(v, 0.0, 0.5, "width_rad"))
    _inertia = field_validator("motor_inertia")(lambda v: _within(v, 1e-6, np.inf, "motor_inertia (kg m^2)"))


class JointTorque(_Disturbance):
    """d2: a constant torque on every joint (one value, or one per joint); the paper uses 10 Nm."""

    SCALABLE: ClassVar[bool] = True

    kind: Literal["joint_torque"] = "joint_torque"
    torque: float | list[float] | Percent = Field(10.0, description="Nm: one for every joint, one per joint, or a "
                                                 "share of the arm's smallest torque limit on every joint: 20%")

    @field_validator("torque", mode="before")
    @classmethod
    def _share(cls, v):
        return check_share(v, "the arm's smallest joint torque limit")

    def torques(self, tau_max: np.ndarray) -> np.ndarray:
        """The torque on each joint of an arm with these limits, Nm."""
        if isinstance(self.torque, str):
            return np.full(len(tau_max), share_of(self.torque, float(np.min(tau_max))))
        return np.broadcast_to(np.asarray(self.torque, float), (len(tau_max),)).copy()


class EndEffectorForce(_Disturbance):
    """d3: a constant force at the end effector in the world frame; the paper uses [20, 20, 20] N."""

    SCALABLE: ClassVar[bool] = True

    kind: Literal["ee_force"] = "ee_force"
    force: tuple[float, float, float] = (20.0, 20.0, 20.0)


class Payload(_Disturbance):
    """A rigid payload fixed to the end effector from the onset (and taken off at ``end_s``)."""

    kind: Literal["payload"] = "payload"
    mass: float = Field(..., gt=0, description="kg")
    com: tuple[float, float, float] = Field((0.0, 0.0, 0.0), description="its centre of mass, m, in the "
                                            "end-effector frame")
    inertia: tuple[float, float, float] = Field((0.0, 0.0, 0.0), description="principal moments about its COM, "
                                                "kg m^2, along the end-effector frame's axes (0: a point mass)")

    _inertia = field_validator("inertia")(lambda v: _within(v, 0.0, np.inf, "a moment of inertia"))


class JointDamping(_Disturbance):
    """Viscous friction in the joints from the onset: a torque -damping dq (Nm s/rad, per joint)."""

    SCALABLE: ClassVar[bool] = True

    kind: Literal["joint_damping"] = "joint_damping"
    damping: float | list[float] = Field(..., description="Nm s/rad")

    _damping = field_validator("damping")(lambda v: _within(v, 0.0, np.inf, "damping"))


# sensor faults: what the plant publishes, not what the arm does (plant_sim.sensors; docs/faults.md). Active
# ones apply in the order of the scenario's list.


class SensorNoise(_Disturbance):
    """Zero-mean Gaussian noise added to each measured q (std ``q_std``, rad) and dq (``dq_std``, rad/s)."""

    SCALABLE: ClassVar[bool] = True

    kind: Literal["sensor_noise"] = "sensor_noise"
    q_std: PerJoint = Field(0.0, description="rad")
    dq_std: PerJoint = Field(0.0, description="rad/s")

    _std = field_validator("q_std", "dq_std")(lambda v: _within(v, 0.0, np.inf, "a standard deviation"))


class SensorBias(_Disturbance):
    """A constant offset on the measured q (rad) and dq (rad/s)."""

    SCALABLE: ClassVar[bool] = True

    kind: Literal["sensor_bias"] = "sensor_bias"
    q: PerJoint = Field(0.0, description="rad")
    dq: PerJoint = Field(0.0, description="rad/s")


class SensorDrift(_Disturbance):
    """An offset growing linearly from the onset: q_rate (rad/s) x (t - onset_s), likewise dq_rate (rad/s^2)."""

    SCALABLE: ClassVar[bool] = True

    kind: Literal["sensor_drift"] = "sensor_drift"
    q_rate: PerJoint = Field(0.0, description="rad/s")
    dq_rate: PerJoint = Field(0.0, description="rad/s^2")


class SensorStuck(_Disturbance):
    """The listed joints' measured q and dq freeze at their values at the onset."""

    kind: Literal["sensor_stuck"] = "sensor_stuck"
    joints: list[int] = Field(..., min_length=1, description="joint indices, 0-based")


class EncoderQuantization(_Disturbance):
    """The measured q is rounded to the encoder's resolution, 2 pi / counts_per_rev (dq is not)."""

    kind: Literal["encoder_quantization"] = "encoder_quantization"
    counts_per_rev: int = Field(..., ge=2, description="counts per revolution of the joint")


class SensorDelay(_Disturbance):
    """The measured q and dq are the arm's true ones of ``delay_s`` ago (a slow bus, a filter's lag), taken
    from the plant's physics steps: the delay is rounded to whole steps, and must be at least one."""

    kind: Literal["sensor_delay"] = "sensor_delay"
    delay_s: float = Field(..., gt=0, le=1.0, description="s, rounded to whole physics steps (at most 1 s)")


DISTURBANCES = (
    # every kind a scenario's disturbances may hold, one a line: the arm's, then the measurement's. Each has
    # its effect, what it does to the plant and to the feasibility check, in harness.model.faults
    ActuatorFault,
    TorqueLimit,
    DeadJoint,
    TorqueRipple,
    Backlash,
    JointTorque,
    EndEffectorForce,
    Payload,
    JointDamping,
    CoulombFriction,
    SensorNoise,
    SensorBias,
    SensorDrift,
    SensorStuck,
    EncoderQuantization,
    SensorDelay,
)

DisturbanceSpec = Annotated[Union[DISTURBANCES], Field(discriminator="kind")]


# ---------------------------------------------------------------- jitter


class Latency(Strict):
    """A latency of ``constant_ms`` plus a random part: uniform on [0, random_ms] or exponential with that mean;
    plus, with probability ``spike_probability`` per message, a spike of ``spike_ms`` more."""

    constant_ms: float = Field(0.0, ge=0, le=MAX_WAIT_MS)
    random_ms: float = Field(0.0, ge=0, le=MAX_WAIT_MS)
    distribution: Literal["uniform", "exponential"] = "uniform"
    spike_probability: float = Field(0.0, ge=0, le=1)
    spike_ms: float = Field(0.0, ge=0, le=MAX_WAIT_MS)


class BurstLoss(Strict):
    """Gilbert-Elliott loss: a link that is good or bad, switching at each message; losses come in bursts.

    From good it turns bad with ``p_enter_bad``, from bad good with ``p_leave_bad`` (a burst lasts
    1 / p_leave_bad messages on average); a message is lost with ``loss_in_bad`` (``loss_in_good``)."""

    p_enter_bad: float = Field(..., gt=0, le=1)
    p_leave_bad: float = Field(..., gt=0, le=1)
    loss_in_bad: float = Field(1.0, ge=0, le=1)
    loss_in_good: float = Field(0.0, ge=0, le=1)


class Partition(Strict):
    """Nothing crosses the link for ``duration_s`` from ``onset_s``: every state and command is lost."""

    onset_s: float = Field(..., ge=0, le=MAX_WAIT_S)
    duration_s: float = Field(..., gt=0, le=MAX_WAIT_S)


class CommandDuplication(Strict):
    """Each command arrives twice with probability ``probability``, the copy ``lag_ms`` after the original (a
    retransmission whose first delivery did get through). The plant applies a command once: a copy that
    comes due after it took effect is refused as stale."""

    probability: float = Field(..., gt=0, le=1, description="per command")
    lag_ms: float = Field(0.0, ge=0, le=MAX_WAIT_MS, description="ms from the original's time to take effect to the copy's")


class CommandReorder(Strict):
    """With probability ``probability`` a command is held back ``delay_ms`` beyond its latency (another route, a
    queue), so the commands after it overtake it. The plant never goes back to an older command: one that
    comes due after a newer one took effect is refused as stale."""

    probability: float = Field(..., gt=0, le=1, description="per command")
    delay_ms: float = Field(..., gt=0, le=MAX_WAIT_MS, description="ms added to the held-back command's latency")


class Jitter(Strict):
    state_latency: Latency = Latency()
    command_latency: Latency = Latency()
    state_drop_probability: float = Field(0.0, ge=0, lt=1)
    command_drop_probability: float = Field(0.0, ge=0, lt=1)
    state_burst_loss: BurstLoss | None = None
    command_burst_loss: BurstLoss | None = None
    partitions: list[Partition] = []
    command_duplication: CommandDuplication | None = None
    command_reorder: CommandReorder | None = None


# ---------------------------------------------------------------- checks


# a limit of ``checks:`` -> (the check it is reported as, the metric and reduction of the criterion it reads as), judged
# over the whole run against ``<= limit`` in the metric's own unit
LIMIT_CRITERIA: dict[str, tuple[str, str, str]] = {
    "ee_rmse_max_m": ("ee_rmse", "ee_error", "rms"),
    "ee_max_err_max_m": ("ee_max_err", "ee_error", "max"),
}


class Checks(Strict):
    """Limits the run must meet; any that is set and missed fails the run.

    Sugar for criteria where one says the same (``as_criteria``: the limits of ``LIMIT_CRITERIA``, and no
    error events unless allowed), judged by the criteria's code and reported under the check's own name; the
    others bound a metric of the run that no criterion's series gives bit for bit (harness.evaluate.checks)."""

    ee_rmse_max_m: float | None = Field(None, gt=0)
    ee_max_err_max_m: float | None = Field(None, gt=0)
    joint_rmse_max_rad: float | None = Field(None, gt=0)
    latency_p99_max_ms: float | None = Field(None, gt=0)
    drops_max: int | None = Field(None, ge=0)
    allow_error_events: bool = Field(False, description="an error event (watchdog, abort) fails the run unless true")

    def as_criteria(self) -> dict[str, Criterion]:
        """The criteria these limits read as, by the name of the check each is reported as."""
        out = {name: Criterion(name=name, metric=metric, reduce=how, success=limit)
               for field_name, (name, metric, how) in LIMIT_CRITERIA.items()
               if (limit := getattr(self, field_name)) is not None}
        if not self.allow_error_events:
            out["error_events"] = Criterion(name="error_events", metric="error_events", reduce="count", success=0)
        return out


# ---------------------------------------------------------------- initial state


class InitialState(Strict):
    """Where the plant starts instead of the reference's first sample (hold paths hold this pose)."""

    q: list[float] = Field(..., description="joint positions, rad")
    dq: list[float] | None = Field(None, description="joint velocities, rad/s (default: at rest)")


# ---------------------------------------------------------------- the scenario


class RobotFacts(Protocol):
    """What validation needs to know of an arm (harness.model.robots.Robot has it)."""

    nq: int
    joint_names: tuple[str, ...]
    q_min: np.ndarray
    q_max: np.ndarray
    dq_max: np.ndarray


RobotOf = Callable[[RobotSpec], RobotFacts]  # a robot by name or file; ValueError (saying why) when unusable


MAX_REPEAT = 1000  # runs of one scenario: a night of 10 s runs
NAME_MAX = 200  # characters of a scenario's name: the run folder adds a stamp, a suite job an override suffix
WATCHDOG_PERIODS = 5  # the default watchdog, in control periods: 50 ms at 100 Hz, 25 ms at 200 Hz
WATCHDOG_MIN_MS = 20.0  # and never less than this


class Scenario(Strict):
    """One run. Validation context (``parse_scenario`` sets it): ``robots``, a ``RobotOf`` that checks the
    robot name and the fields sized by the robot; ``resolve_controller`` False keeps the controller
    section unresolved (see harness.contract.controllers)."""

    name: str = Field(..., pattern=r"^[A-Za-z0-9_.-]+$", max_length=NAME_MAX, description="used in the run folder's "
                      "name (with a time stamp: a file name has at most 255 bytes)")
    description: str = ""
    robot: RobotSpec = Field("serial_3r", description="a built-in arm's name, a URDF/MJCF/robot-mapping file, or "
                             "a mapping {file, ee_frame, joints, q_home, tau_rate_max, limits} (harness.contract.robot_file)")
    plant: Literal[tuple(PLANTS)] = "sim"  # type: ignore[valid-type]  # harness.contract.plants
    clock: Literal[tuple(c.value for c in Clock)] = Clock.LOCKSTEP.value  # type: ignore[valid-type]
    duration_s: float = Field(10.0, gt=0, le=3600)
    control_rate_hz: float = Field(100.0, gt=0, le=1000)
    physics_rate_hz: float = Field(1000.0, gt=0, le=10000)
    seed: int = Field(0, ge=0)
    controller: SerializeAsAny[ControllerConfig] = Field({"kind": DEFAULT_KIND}, validate_default=True)
    path: PathSpec
    disturbances: list[DisturbanceSpec] = []
    jitter: Jitter = Jitter()
    watchdog_ms: float | None = Field(None, gt=0, le=MAX_WAIT_MS, description="realtime: no fresh command for this long stops the arm; "
                                      "default: WATCHDOG_PERIODS control periods, never under WATCHDOG_MIN_MS")
    lockstep_timeout_s: float = Field(10.0, gt=0, le=MAX_WAIT_S, description="lockstep: wall time to wait for a command "
                                      "before declaring the controller dead")
    checks: Checks = Checks()
    criteria: list[Criterion] = Field([], description="expectations judged one by one, each SUCCESS, ACCEPTABLE or "
                                      "FAILURE (harness.contract.criteria)")
    expect: Literal["success", "failure", "error"] = Field(
        "success", description="what the run must come to: success (SUCCESS or ACCEPTABLE), failure (a criterion or "
        "check fails: a scenario that must fail, e.g. a partition that must trip the watchdog) or error (the harness "
        "must refuse to make it, e.g. an infeasible reference)")
    initial: InitialState | None = None
    allow_infeasible: bool = Field(False, description="run even when the reference needs more torque (or torque "
                                   "rate) than the arm has, after faults and loads (harness.model.feasibility): a "
                                   "warning instead of an error")
    repeat: int = Field(1, ge=1, le=MAX_REPEAT, description="runs of the scenario (harness.run.repeat): more than "
                        "one gives a pass rate with its 95 % Wilson interval, and the verdict is min_pass_rate's")
    repeat_seeds: Literal["derived", "same"] = Field(
        "derived", description="the repeats' seeds: derived (run i has seed + i: a sample over the seeded faults and "
        "noise) or same (every run the scenario's seed: in lockstep a determinism check, the runs must be identical)")
    min_pass_rate: float = Field(1.0, gt=0, le=1, description="of repeated runs, the share that must pass for the "
                                 "scenario to pass")

    @field_validator("controller", mode="before")
    @classmethod
    def _controller(cls, v: Any, info: ValidationInfo) -> ControllerConfig:
        ctx = info.context or {}
        return validate_controller(v, resolve=ctx.get("resolve_controller", True), context=ctx)

    @field_validator("robot", mode="before")
    @classmethod
    def _known_robot(cls, v: Any, info: ValidationInfo) -> RobotSpec:
        if isinstance(v, dict):
            try:
                v = RobotFile.model_validate(v)
            except ValidationError as exc:  # one message, not one per member of the str | mapping union
                raise ValueError("; ".join(f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors()))
        elif not isinstance(v, (str, RobotFile)):
            raise ValueError(f"expected a robot name, a file or a mapping, got {type(v).__name__}")
        robots = (info.context or {}).get("robots")
        if robots is not None:
            robots(v)  # its ValueError says why: an unknown name, a missing file, a broken description
        return v

    @model_validator(mode="after")
    def _rates(self, info: ValidationInfo):
        ratio = self.physics_rate_hz / self.control_rate_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                f"physics_rate_hz ({self.physics_rate_hz}) must be a whole multiple of control_rate_hz ({self.control_rate_hz})"
            )
        labels = [c.label for c in self.criteria]
        twice = sorted({x for x in labels if labels.count(x) > 1})
        if twice:
            raise ValueError(f"criteria: {', '.join(twice)} named twice; give each a name")
        for i, c in enumerate(self.criteria):
            if isinstance(c.window.after, int) and not 0 <= c.window.after < len(self.disturbances):
                raise ValueError(f"criteria.{i}.window.after: disturbance {c.window.after} does not exist "
                                 f"(the scenario has {len(self.disturbances)})")
            # a condition onset is watched from onset_s: no disturbance starts before it
            opens = earliest_judged(c, [d.onset_s for d in self.disturbances])
            if opens is not None and opens >= self.duration_s:
                raise ValueError(f"criteria.{i}.window: what it judges starts at {opens:g} s at the earliest "
                                 f"({c.window.describe()}), not before the run's end at {self.duration_s:g} s: "
                                 "it would never judge anything")
        if sum(isinstance(d, Backlash) for d in self.disturbances) > 1:
            raise ValueError("more than one backlash: a transmission has one play; give its per-joint widths in one")
        for i, d in enumerate(self.disturbances):
            if isinstance(d, SensorDelay) and round(d.delay_s * self.physics_rate_hz) < 1:
                raise ValueError(f"disturbances.{i}.delay_s ({d.delay_s} s) is under one physics step "
                                 f"(1 / physics_rate_hz = {1 / self.physics_rate_hz:g} s)")
        robots = (info.context or {}).get("robots")
        if robots is not None:
            _check_sized_by_robot(self, robots(self.robot))
        return self

    @property
    def watchdog_limit_ms(self) -> float:
        """The watchdog in force: the scenario's, else a number of control periods (one dropped state and a
        few ms of latency must not trip it: at 100 Hz the old fixed 20 ms was two periods), never under the
        FR3's own tolerance for a silent controller (the bridge keeps writing at 1 kHz regardless)."""
        if self.watchdog_ms is not None:
            return self.watchdog_ms
        return max(WATCHDOG_PERIODS * 1e3 / self.control_rate_hz, WATCHDOG_MIN_MS)

    @property
    def robot_label(self) -> str:
        return robot_label(self.robot)

    @property
    def control_period_ns(self) -> int:
        return round(1e9 / self.control_rate_hz)

    @property
    def substeps(self) -> int:
        return round(self.physics_rate_hz / self.control_rate_hz)

    @property
    def n_steps(self) -> int:
        return int(round(self.duration_s * self.control_rate_hz))

    @property
    def records_in_batches(self) -> bool:
        """Whether the run's processes send the records only the log needs in batches (docs/wire.md,
        "Records in batches"): lockstep on a plant that sends them (the sim). The runner's recorder, the plant
        and the controller all go by this."""
        return self.clock == Clock.LOCKSTEP and PLANTS[self.plant].batches

    @property
    def commands_in_batches(self) -> bool:
        """Records in batches with a controller the runner starts itself: the recorder does not hear commands
        live, the controller sends their records in its batches and the plant those it refuses as not
        authentic (the runner passes both ``--commands-in-batches``). An external controller's are heard live."""
        return self.records_in_batches and not isinstance(self.controller, ExternalController)


def _check_sized_by_robot(sc: Scenario, r: RobotFacts) -> None:
    for i, d in enumerate(sc.disturbances):
        for name in ("gain", "tau_max", "torque", "damping", "q_std", "dq_std", "q", "dq", "q_rate", "dq_rate",
                     "amplitude", "cycles_per_rev", "phase_rad", "width_rad", "motor_inertia"):
            v = getattr(d, name, None)
            if isinstance(v, list) and len(v) != r.nq:
                raise ValueError(f"disturbances.{i}.{name} has {len(v)} values; robot {sc.robot_label} has {r.nq} joints")
        if any(not 0 <= j < r.nq for j in getattr(d, "joints", ())):  # joint indices, whatever the kind
            raise ValueError(f"disturbances.{i}.joints {d.joints}: robot {sc.robot_label} has joints 0..{r.nq - 1}")
        if isinstance(d.onset_when, JointSpeed) and d.onset_when.joint >= r.nq:
            raise ValueError(f"disturbances.{i}.onset_when.joint {d.onset_when.joint}: robot {sc.robot_label} has "
                             f"joints 0..{r.nq - 1}")
    if sc.initial is None:
        return
    for name, v in (("q", sc.initial.q), ("dq", sc.initial.dq)):
        if v is not None and len(v) != r.nq:
            raise ValueError(f"initial.{name} has {len(v)} values; robot {sc.robot_label} has {r.nq} joints")
    for j, (v, lo, hi) in enumerate(zip(sc.initial.q, r.q_min, r.q_max)):
        if not lo <= v <= hi:
            raise ValueError(f"initial.q[{j}] = {v} rad is outside {r.joint_names[j]}'s limits [{lo}, {hi}]")
    for j, (v, lim) in enumerate(zip(sc.initial.dq or [], r.dq_max)):
        if abs(v) > lim:
            raise ValueError(f"initial.dq[{j}] = {v} rad/s is over {r.joint_names[j]}'s limit {lim}")


def _field_path(loc: tuple, data: dict) -> str:
    # pydantic puts a discriminated union's tag in the location (path.hypotrochoid.c); users wrote path.c
    path, dists = data.get("path"), data.get("disturbances")
    tags = {str(path.get("kind", ""))} if isinstance(path, dict) else set()
    if isinstance(dists, list):
        tags |= {str(d.get("kind", "")) for d in dists if isinstance(d, dict)}
        tags |= {str(d["onset_when"].get("kind", "")) for d in dists
                 if isinstance(d, dict) and isinstance(d.get("onset_when"), dict)}
    parts = [str(p) for i, p in enumerate(loc) if not (isinstance(p, str) and p in tags and i > 0)]
    return ".".join(parts) or "(top level)"


def parse_scenario(text: str, source: str = "<string>", overrides: dict | None = None, *,
                   robots: RobotOf | None = None, resolve_controller: bool = True, folder: Path | None = None) -> Scenario:
    """Validate scenario YAML. ``robots``: check the robot and what it sizes (see ``Scenario``); ``folder``:
    where relative controller files are (they become absolute and must exist)."""
    data = parse_yaml(text, source, ScenarioError)
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: expected a mapping of fields at the top level, got {type(data).__name__}")
    if overrides:
        data = {**data, **{k: v for k, v in overrides.items() if v is not None}}
    if folder is not None:
        data = anchor_files(data, folder, controller=resolve_controller)
    try:
        sc = Scenario.model_validate(data, context={"robots": robots, "resolve_controller": resolve_controller})
    except ValidationError as exc:
        lines = [f"{source}: {len(exc.errors())} problem(s):"]
        for err in exc.errors():
            lines.append(f"  field {_field_path(err['loc'], data)}: {err['msg']}")
        raise ScenarioError("\n".join(lines)) from None
    if folder is not None and resolve_controller:
        for name in sc.controller.file_fields:
            value = getattr(sc.controller, name)
            if value is not None and not Path(value).is_file():
                raise ScenarioError(f"{source}: field controller.{name}: no file at {value}")
    return sc


def load_scenario(path: str | Path, overrides: dict | None = None, *, robots: RobotOf | None = None,
                  resolve_controller: bool = True) -> Scenario:
    """``parse_scenario`` of a file; relative controller files are taken relative to it."""
    path = Path(path)
    text = read_user_text(path, ScenarioError, what="scenario")
    return parse_scenario(text, str(path), overrides, robots=robots, resolve_controller=resolve_controller,
                          folder=path.parent)


def anchor_files(data: dict, folder: Path, controller: bool = True) -> dict:
    """Scenario data with relative file paths (the robot's; the controller's, unless ``controller`` is
    False) made absolute against ``folder``.

    Done where the file naming them is still known: the processes read a copy of the scenario in the
    run folder, and suite variants are written elsewhere."""
    data = {**data, "robot": anchor_robot(data["robot"], folder)} if "robot" in data else data
    ctrl = data.get("controller")
    if not controller or not isinstance(ctrl, dict):
        return data
    try:
        names = registration(ctrl.get("kind", DEFAULT_KIND)).config.file_fields
    except ValueError:
        return data  # an unknown kind: validation says so
    fixed = {k: str((folder / v).resolve()) for k, v in ctrl.items()
             if k in names and isinstance(v, str) and not Path(v).is_absolute()}
    return {**data, "controller": {**ctrl, **fixed}} if fixed else data


def declared_expectation(path: str | Path) -> str:
    """The ``expect`` a scenario file declares, read without validating it: a scenario that must be refused
    (``expect: error``) is usually one that does not validate or cannot be prepared."""
    try:
        data = parse_yaml(read_user_text(path, ScenarioError), str(path), ScenarioError)
    except ScenarioError:
        return SUCCESS
    v = data.get("expect") if isinstance(data, dict) else None
    return v if v in (SUCCESS, FAILURE, "error") else SUCCESS


def declared_repeat(path: str | Path) -> int:
    """The ``repeat`` a scenario file declares, read without validating it (1 when it says none, or the file
    does not read: the run that follows says why)."""
    try:
        data = parse_yaml(read_user_text(path, ScenarioError), str(path), ScenarioError)
    except ScenarioError:
        return 1
    v = data.get("repeat") if isinstance(data, dict) else None
    return v if isinstance(v, int) and not isinstance(v, bool) and v > 1 else 1
