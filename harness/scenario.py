"""Scenario files: the schema, and loading with errors that name file, field and reason.

A scenario is everything a run needs: which robot and plant, which clock, how
long, the controller and its options, the path, the disturbances, the injected
timing jitter and the checks the run must pass. Plant and controller processes
both load the same file, so there is one source of truth per run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal, Union

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from harness.paths import PathSpec
from harness.robots import robot_names


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# ---------------------------------------------------------------- controllers


class ComputedTorque(_Strict):
    """Computed torque with pinocchio: tau = M(q)(ddq_ref + Kd e_dot + Kp e) + C dq + g."""

    kind: Literal["computed_torque"] = "computed_torque"
    kp: float = Field(400.0, gt=0, description="position gain, 1/s^2")
    kd: float = Field(40.0, gt=0, description="velocity gain, 1/s")


class Excitation(_Strict):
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


class ZeroTorque(_Strict):
    """Passive data: the arm moves under gravity alone (zero joint torque)."""

    kind: Literal["zero_torque"] = "zero_torque"


class KoopmanMpc(_Strict):
    """Linear MPC (PIQP) on a learned Koopman model, the linear GESO's estimate inside its prediction.

    Cost: q_weight |q - q_ref|^2 + p_weight |second half of x - its reference|^2 + r_weight |u|^2
    per step over the horizon; the second half of x is the momentum M(q) dq for a momentum model
    and dq for NLK. Gains k1/k2: the paper uses 40/800 in simulation, 100/2000 on the FR3.
    """

    kind: Literal["koopman_mpc"] = "koopman_mpc"
    model: str = Field(..., description="model file from hil train; a relative path is relative to the scenario file")
    observer: bool = Field(True, description="use the GESO's disturbance estimate in the prediction")
    k1: float = Field(40.0, gt=0)
    k2: float = Field(800.0, gt=0)
    horizon: int = Field(20, ge=1, le=200, description="prediction horizon S, steps")
    blocks: list[int] | None = Field(None, description="move blocking: inputs held for these many steps; sum = horizon")
    q_weight: float = Field(1e4, ge=0)
    p_weight: float = Field(1.0, ge=0)
    r_weight: float = Field(1e-4, ge=0)
    du_weight: float = Field(0.0, ge=0, description="weight on the torque's change per step, 1/Nm^2 (0: the paper's cost)")
    joint_limits: bool = Field(True, description="constrain the predicted joint positions to the robot's limits")
    delay_ms: float = Field(0.0, ge=0, description="plan from the state predicted this far ahead with the input in "
                            "force: the expected state->torque latency of a realtime loop (0 in lockstep)")
    limit_stride: int = Field(5, ge=1, description="bound the predicted joint positions every this many steps")
    eps: float = Field(1e-6, gt=0, description="solver tolerance (absolute and relative)")
    max_iter: int = Field(50, ge=1)

    @model_validator(mode="after")
    def _blocks(self):
        if self.blocks is not None and (sum(self.blocks) != self.horizon or min(self.blocks) < 1):
            raise ValueError(f"blocks {self.blocks} must be positive and sum to horizon {self.horizon}")
        return self


ControllerSpec = Annotated[Union[ComputedTorque, Excitation, ZeroTorque, KoopmanMpc], Field(discriminator="kind")]


# ---------------------------------------------------------------- disturbances


class _Disturbance(_Strict):
    onset_s: float = Field(0.0, ge=0, description="time the disturbance starts acting")
    end_s: float | None = Field(None, gt=0, description="time it stops (default: never)")

    @model_validator(mode="after")
    def _window(self):
        if self.end_s is not None and self.end_s <= self.onset_s:
            raise ValueError(f"end_s ({self.end_s}) must be after onset_s ({self.onset_s})")
        return self


class ActuatorFault(_Disturbance):
    """d1: the actuators deliver (1 + gain) u; the paper uses gain = -0.6."""

    kind: Literal["actuator_fault"] = "actuator_fault"
    gain: float = Field(-0.6, ge=-1.0, le=1.0)


class JointTorque(_Disturbance):
    """d2: a constant torque on every joint (one value, or one per joint); the paper uses 10 Nm."""

    kind: Literal["joint_torque"] = "joint_torque"
    torque: float | list[float] = 10.0


class EndEffectorForce(_Disturbance):
    """d3: a constant force at the end effector in the world frame; the paper uses [20, 20, 20] N."""

    kind: Literal["ee_force"] = "ee_force"
    force: tuple[float, float, float] = (20.0, 20.0, 20.0)


DisturbanceSpec = Annotated[Union[ActuatorFault, JointTorque, EndEffectorForce], Field(discriminator="kind")]


# ---------------------------------------------------------------- jitter


class Latency(_Strict):
    """A latency of ``constant_ms`` plus a random part: uniform on [0, random_ms] or exponential with that mean."""

    constant_ms: float = Field(0.0, ge=0)
    random_ms: float = Field(0.0, ge=0)
    distribution: Literal["uniform", "exponential"] = "uniform"


class Jitter(_Strict):
    state_latency: Latency = Latency()
    command_latency: Latency = Latency()
    state_drop_probability: float = Field(0.0, ge=0, lt=1)
    command_drop_probability: float = Field(0.0, ge=0, lt=1)


# ---------------------------------------------------------------- checks


class Checks(_Strict):
    """Limits the run must meet; any that is set and missed fails the run."""

    ee_rmse_max_m: float | None = Field(None, gt=0)
    ee_max_err_max_m: float | None = Field(None, gt=0)
    joint_rmse_max_rad: float | None = Field(None, gt=0)
    latency_p99_max_ms: float | None = Field(None, gt=0)
    drops_max: int | None = Field(None, ge=0)
    allow_error_events: bool = Field(False, description="an error event (watchdog, abort) fails the run unless true")


# ---------------------------------------------------------------- initial state


class InitialState(_Strict):
    """Where the plant starts instead of the reference's first sample (hold paths hold this pose)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
    q: list[float] = Field(..., description="joint positions, rad")
    dq: list[float] | None = Field(None, description="joint velocities, rad/s (default: at rest)")


# ---------------------------------------------------------------- the scenario


class Scenario(_Strict):
    name: str = Field(..., pattern=r"^[A-Za-z0-9_.-]+$", description="used in the run folder's name")
    description: str = ""
    robot: str = "serial_3r"
    plant: Literal["sim", "fr3"] = "sim"
    clock: Literal["lockstep", "realtime"] = "lockstep"
    duration_s: float = Field(10.0, gt=0, le=3600)
    control_rate_hz: float = Field(100.0, gt=0, le=1000)
    physics_rate_hz: float = Field(1000.0, gt=0, le=10000)
    seed: int = Field(0, ge=0)
    controller: ControllerSpec = ComputedTorque()
    path: PathSpec
    disturbances: list[DisturbanceSpec] = []
    jitter: Jitter = Jitter()
    watchdog_ms: float = Field(20.0, gt=0, description="realtime: no fresh command for this long stops the arm")
    lockstep_timeout_s: float = Field(10.0, gt=0, description="lockstep: wall time to wait for a command before declaring the controller dead")
    checks: Checks = Checks()
    initial: InitialState | None = None

    @field_validator("robot")
    @classmethod
    def _known_robot(cls, v: str) -> str:
        names = robot_names()
        if v not in names:
            raise ValueError(f"unknown robot {v!r}; known robots: {', '.join(names)}")
        return v

    @model_validator(mode="after")
    def _rates(self):
        ratio = self.physics_rate_hz / self.control_rate_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                f"physics_rate_hz ({self.physics_rate_hz}) must be a whole multiple of control_rate_hz ({self.control_rate_hz})"
            )
        for i, d in enumerate(self.disturbances):
            if isinstance(d, JointTorque) and isinstance(d.torque, list):
                from harness.robots import load_robot

                n = load_robot(self.robot).nq
                if len(d.torque) != n:
                    raise ValueError(f"disturbances.{i}.torque has {len(d.torque)} values; robot {self.robot} has {n} joints")
        if self.initial is not None:
            _check_initial(self.initial, self.robot)
        return self

    @property
    def control_period_ns(self) -> int:
        return round(1e9 / self.control_rate_hz)

    @property
    def substeps(self) -> int:
        return round(self.physics_rate_hz / self.control_rate_hz)

    @property
    def n_steps(self) -> int:
        return int(round(self.duration_s * self.control_rate_hz))


def _check_initial(initial: InitialState, robot_name: str) -> None:
    from harness.robots import load_robot

    r = load_robot(robot_name)
    for name, v in (("q", initial.q), ("dq", initial.dq)):
        if v is not None and len(v) != r.nq:
            raise ValueError(f"initial.{name} has {len(v)} values; robot {robot_name} has {r.nq} joints")
    for j, (v, lo, hi) in enumerate(zip(initial.q, r.q_min, r.q_max)):
        if not lo <= v <= hi:
            raise ValueError(f"initial.q[{j}] = {v} rad is outside {r.joint_names[j]}'s limits [{lo}, {hi}]")
    for j, (v, lim) in enumerate(zip(initial.dq or [], r.dq_max)):
        if abs(v) > lim:
            raise ValueError(f"initial.dq[{j}] = {v} rad/s is over {r.joint_names[j]}'s limit {lim}")


class ScenarioError(ValueError):
    """A scenario file that cannot be used, with the file, the field and the reason."""


def _field_path(loc: tuple) -> str:
    # pydantic puts the union tag in the location (path.hypotrochoid.c); users wrote path.c
    parts = [str(p) for p in loc if not (isinstance(p, str) and p in _TAGS)]
    return ".".join(parts) or "(top level)"


_TAGS = {"computed_torque", "koopman_mpc", "excitation", "zero_torque", "actuator_fault", "joint_torque", "ee_force",
         "hypotrochoid", "petal", "tricuspid", "helix", "hold", "joint_sine"}


def parse_scenario(text: str, source: str = "<string>", overrides: dict | None = None) -> Scenario:
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{source}: not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: expected a mapping of fields at the top level, got {type(data).__name__}")
    if overrides:
        data = {**data, **{k: v for k, v in overrides.items() if v is not None}}
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        lines = [f"{source}: {len(exc.errors())} problem(s):"]
        for err in exc.errors():
            lines.append(f"  field {_field_path(err['loc'])}: {err['msg']}")
        raise ScenarioError("\n".join(lines)) from None


def load_scenario(path: str | Path, overrides: dict | None = None) -> Scenario:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror}") from None
    sc = parse_scenario(text, str(path), overrides)
    if isinstance(sc.controller, KoopmanMpc):
        model = Path(sc.controller.model)
        if not model.is_absolute():
            model = (path.parent / model).resolve()
        if not model.is_file():
            raise ScenarioError(f"{path}: field controller.model: no model file at {model}")
        # absolute from here on: the processes read a copy of the scenario in the run folder
        sc = sc.model_copy(update={"controller": sc.controller.model_copy(update={"model": str(model)})})
    return sc
