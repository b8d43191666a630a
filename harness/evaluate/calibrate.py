"""Calibrating the sim plant from an arm's own logs (``hil calibrate``), with MuJoCo's ``mujoco.sysid``.

What is fitted: per driven joint the rotor inertia (MuJoCo joint ``armature``), viscous ``damping`` and Coulomb
friction (``frictionloss``), a payload at the end effector (mass and centre of mass in the end-effector site's
frame, the body harness.model.robots welds there) and the command-to-torque delay: the ``dynamics:`` block of
a robot file (harness.contract.robot_file.Dynamics), which every process reads.

How: the residual is MuJoCo's own rollout against the log. Each log is cut into windows of ``window_s``
(0.3 s: long enough that the drive terms show in the motion, short enough that an open-loop rollout does not
drift off): each window starts from the logged state and is stepped under the logged torques, and its q and
dq are compared with the logged ones at the log's samples (``sysid.model_residual`` with a rollout of the
windows, ``sysid_rollout``). ``sysid.optimize`` (MuJoCo's box-bounded least squares) fits the parameters on
the fitting logs, ``sysid.calculate_intervals`` gives each a 95 % interval from the Jacobian at the optimum,
and ``sysid.default_report`` writes the HTML report (the rollouts before and after). A parameter whose interval
is wider than its bounds (or infinite: the covariance is singular in it) is not identified by these data: it
is reported so and not written (the description's own value stays). The intervals take the residuals as
independent; along one rollout they are not (an error in its first state stays in all of it), so on noisy
logs they come out narrower than the errors are, about 2x on the 3R with encoder-like noise.

The residual of a sample is logged less rolled-out q and dq, each over the log's spread of that signal
(``Windows.residual``: sysid's default divides by a column's norm, which a joint held still makes zero).

The torque a log says reached the joints (what a state's ``effort`` means, docs/wire.md):

- ``state`` (the sim plant; the FR3 bridge at the control rate): ``effort`` of state k is the torque in force
  up to its instant, so it acted over (t[k-1], t[k]]; gravity included.
- ``state_raw`` (the FR3 bridge, every 1 kHz cycle): ``tau_J_d``, the torque the robot was sent, without
  gravity: the robot compensates the weight of its links and of the load it was told of (the bridge sets
  the run's robot file's payload with setLoad) itself, continuously. So the candidate models hold their
  links up (MuJoCo's ``gravcomp``) and let a payload weigh, and the torques that held a configured load up
  are added to the logged ones (``configured_load_torques``): a payload nobody configured shows in its
  weight and its inertia both.

A log with ``state_raw`` is read from it (1 kHz, on the robot's own clock, which its samples carry), else from
``state``. Sample times are the stamps put on the sampling period's grid (exact in lockstep; the wall clock's
jitter stays below half a period).
"""

from __future__ import annotations

import logging
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Sequence

import mujoco
import numpy as np
import yaml

from harness.contract import wire
from harness.contract.errors import HilError, LogError, ModelError
from harness.contract.robot_file import Dynamics, RobotSpec, is_robot_path, robot_file, robot_label
from harness.log.reader import read_log
from harness.model.robots import PAYLOAD_BODY, Robot, load_robot, payload_inertia

if TYPE_CHECKING:
    from mujoco.sysid import ModelSequences, ParameterDict, TimeSeries

KINDS = ("armature", "damping", "frictionloss", "payload", "delay")
WINDOW_S = 0.3
MAX_WINDOW_S = 5.0  # an open-loop rollout much longer than this diverges whatever the parameters
VALIDATION_FRACTION = 0.25  # one log only: its last quarter validates
RAW_PERIOD_S = 1e-3  # state_raw: one FR3 cycle
MAX_ITERS = 60
# bounds, wide enough for a 3R rod arm and an FR3 with heavy rotors; the intervals are judged against them
ARMATURE_MAX = 2.0  # kg m^2
DAMPING_MAX = 20.0  # N m s/rad
FRICTION_MAX = 10.0  # N m, and at most a quarter of the joint's torque limit
MASS_MAX = 5.0  # kg
COM_MAX = 0.2  # m, each axis
DELAY_MAX_MS = 10.0
DEAD_COLUMN = 1e-7  # a Jacobian column this small against the largest: the parameter moves nothing
MIN_SPREAD = 1e-3  # rad, rad/s: the residual's scale for a signal that hardly moves
AXES = "xyz"
PAYLOAD_NAMES = {"payload[0]": "payload_mass", **{f"payload[{i + 1}]": f"payload_com_{a}" for i, a in enumerate(AXES)}}


# ------------------------------------------------------------------------------ the logs


@dataclass
class Record:
    """One log's samples on its period's grid: ``tau[k]`` acted over (t[k-1], t[k]]."""

    name: str
    path: Path
    k: np.ndarray  # (N,) sample index on the grid: t = k * period
    q: np.ndarray  # (N, nq)
    dq: np.ndarray
    tau: np.ndarray
    period: float  # s
    dt: float  # the physics step the rollouts take, s
    channel: str

    def part(self, lo: float, hi: float, name: str) -> "Record":
        """The samples in the fraction [lo, hi) of the log."""
        n = len(self.k)
        s = slice(int(lo * n), int(hi * n))
        return Record(name, self.path, self.k[s], self.q[s], self.dq[s], self.tau[s], self.period, self.dt,
                      self.channel)


def log_paths(items: Sequence[str | Path]) -> list[Path]:
    """Every log named: a file, or the ``*.mcap`` under a folder (LogError for a folder without any)."""
    out: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            found = sorted(p.rglob("*.mcap"))
            if not found:
                raise LogError(f"{p}: no run logs (*.mcap) in this folder")
            out += found
        else:
            out.append(p)
    if not out:
        raise LogError("no run logs given")
    return out


def base_arm(spec) -> Robot:
    """The arm a robot spec describes without its dynamics block: the rigid bodies a calibration starts from."""
    rf = robot_file(spec) if not (isinstance(spec, str) and not is_robot_path(spec)) else None
    if rf is not None and rf.dynamics is not None:
        spec = rf.model_copy(update={"dynamics": None})
    return load_robot(spec)


def same_bodies(a: Robot, b: Robot) -> bool:
    """Whether two arms have the same rigid bodies: masses, inertias and where bodies and joints sit."""
    if a.model_path == b.model_path:
        return True
    ma, mb = (mujoco.MjModel.from_xml_path(str(r.model_path)) for r in (a, b))
    if (ma.nbody, ma.njnt) != (mb.nbody, mb.njnt):
        return False
    pairs = [(ma.body_mass, mb.body_mass), (ma.body_pos, mb.body_pos), (ma.body_ipos, mb.body_ipos),
             (ma.body_inertia, mb.body_inertia), (ma.jnt_axis, mb.jnt_axis), (ma.jnt_pos, mb.jnt_pos)]
    return all(np.allclose(x, y, rtol=1e-6, atol=1e-9) for x, y in pairs)


def read_record(path: Path, robot: Robot, bodies: Robot | None = None,
                say: Callable[[str], None] = lambda s: None) -> Record:
    """A log's samples for ``robot``; LogError for a damaged log or one without states, ModelError for one of
    another arm: its run's robot without its dynamics has not the rigid bodies of ``bodies`` (default:
    ``robot``'s, which carry no dynamics block)."""
    from harness.evaluate.checks import scenario_of

    log = read_log(path)
    raw = len(log.states_raw) > 0
    states = log.states_raw if raw else log.states
    channel = wire.STATE_RAW if raw else wire.STATE
    if len(states) < 3:
        raise LogError(f"{path}: no {wire.STATE} or {wire.STATE_RAW} messages to calibrate from "
                       f"({len(log.states)} states, {len(log.states_raw)} raw states)")
    names = tuple(states.names)
    if names != robot.joint_names:
        raise ModelError(f"{path}: a log of an arm with joints {list(names)}, not {robot.name}'s "
                         f"{list(robot.joint_names)} (--robot)")
    try:
        sc = scenario_of(log)
    except ValueError as exc:
        raise LogError(str(exc)) from None
    try:
        arm = base_arm(sc.robot)
    except HilError as exc:  # its robot file is not on this machine: the joints are all that can be compared
        say(f"calibrate: {path}: its robot cannot be loaded here ({str(exc).splitlines()[0]}); its joints match")
    else:
        if not same_bodies(arm, bodies or robot):
            raise ModelError(f"{path}: a log of {robot_label(sc.robot)}, whose links (masses, inertias, joint "
                             f"places) are not those of {robot.name} (--robot)")
    period = RAW_PERIOD_S if raw else 1.0 / sc.control_rate_hz
    dt = RAW_PERIOD_S if raw else 1.0 / sc.physics_rate_hz
    # the robot's own clock where the log has it (state_raw): one cycle per sample, where the wall-clock stamps
    # of an arm (or emulator) that runs slower than real time would put gaps between them
    clock = states.robot_time_ns if raw and len(states.robot_time_ns) and (states.robot_time_ns >= 0).all() \
        else states.stamp_ns
    k = np.rint((clock - clock.min()) / (period * 1e9)).astype(np.int64)
    order = np.argsort(k, kind="stable")
    k = k[order]
    keep = np.concatenate([[True], np.diff(k) > 0])  # a second copy of a sample: the first one counts
    idx = order[keep]
    q, dq, tau = states.q[idx], states.dq[idx], states.effort[idx]
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq)) and np.all(np.isfinite(tau))):
        raise LogError(f"{path}: {channel} holds NaN or infinite values")
    if raw:
        tau = tau + configured_load_torques(sc.robot, q)
    return Record(path.parent.name if path.name == "run.mcap" else path.stem, path, k[keep], q, dq, tau, period, dt,
                  channel)


def configured_load_torques(spec, q: np.ndarray) -> np.ndarray:
    """(N, nq): the torques with which an FR3 held up the payload its run's robot file configured (the bridge
    tells the FCI of it, which compensates its weight beside the links'), at the logged joints; zeros
    without one. ``state_raw``'s tau_J_d lacks them as it lacks the links' weight; the candidate models
    compensate the links (gravcomp) but let a payload weigh, so these are added back."""
    from harness.contract.robot_file import payload_of
    from harness.model.dynamics import gravity, pin_robot

    out = np.zeros_like(q)
    load = payload_of(spec)
    if load is None:
        return out
    rf = robot_file(spec)
    held = pin_robot(load_robot(rf.model_copy(update={"dynamics": Dynamics(payload=load)})))
    bare = pin_robot(load_robot(rf.model_copy(update={"dynamics": None})))
    for k in range(len(q)):
        out[k] = gravity(held, q[k]) - gravity(bare, q[k])
    return out


# ------------------------------------------------------------------------------ the model and its parameters


def _joint(spec: mujoco.MjSpec, name: str):
    return next(j for j in spec.joints if j.name == name)


def _payload_body(spec: mujoco.MjSpec, robot: Robot):
    """The payload body, welded at the end-effector site (made on first use, as harness.model.robots does)."""
    body = next((b for b in spec.bodies if b.name == PAYLOAD_BODY), None)
    if body is None:
        site = next(s for s in spec.sites if s.name == robot.ee_frame)
        body = site.parent.add_body(name=PAYLOAD_BODY, explicitinertial=True, gravcomp=0.0)
    return body


def _set_payload(spec: mujoco.MjSpec, robot: Robot, mass: float, com: np.ndarray) -> None:
    body = _payload_body(spec, robot)
    site = next(s for s in spec.sites if s.name == robot.ee_frame)
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, np.asarray(site.quat, float))
    body.pos = np.asarray(site.pos, float) + rot.reshape(3, 3) @ com
    body.mass = max(mass, 1e-9)  # MuJoCo wants a positive mass on a body with an inertial
    body.ipos = [0.0, 0.0, 0.0]
    body.inertia = [payload_inertia(max(mass, 1e-9))] * 3


@dataclass
class Problem:
    """The parameters of one calibration over a base arm's MJCF (``spec``, changed in place by each build)."""

    robot: Robot
    spec: mujoco.MjSpec
    params: ParameterDict
    kinds: tuple[str, ...]
    base: dict[str, np.ndarray]  # what the description has, per kind


def problem(robot: Robot, kinds: Sequence[str], dt: float, gravcomp: bool = False) -> Problem:
    """``gravcomp``: the arm holds its own weight (an FR3's ``state_raw`` torques are without gravity)."""
    from mujoco import sysid

    spec = mujoco.MjSpec.from_file(str(robot.model_path))
    spec.option.timestep = dt
    if gravcomp:  # the links' weight; a payload's weighs (read_record adds what the arm was told to hold)
        for body in spec.bodies:
            body.gravcomp = 0.0 if body.name == PAYLOAD_BODY else 1.0
    m = spec.compile()
    n = robot.nq
    jids = [m.joint(j).id for j in robot.joint_names]
    dofs = [int(m.jnt_dofadr[j]) for j in jids]
    base = {"armature": m.dof_armature[dofs].copy(), "damping": m.dof_damping[dofs].copy(),
            "frictionloss": m.dof_frictionloss[dofs].copy()}
    held = robot.dynamics.payload if robot.dynamics is not None else None  # a calibrated arm's, recalibrated
    base["payload_mass"] = np.array([held.mass if held else 0.0])
    base["payload_com"] = np.asarray(held.com if held else [0.0, 0.0, 0.0], float)
    base["delay_ms"] = np.array([robot.command_delay_s * 1e3])
    params = sysid.ParameterDict()
    upper = {"armature": np.full(n, ARMATURE_MAX), "damping": np.full(n, DAMPING_MAX),
             "frictionloss": np.minimum(FRICTION_MAX, 0.25 * np.asarray(robot.tau_max, float))}
    for kind in ("armature", "damping", "frictionloss"):
        if kind not in kinds:
            continue
        for i, name in enumerate(robot.joint_names):
            def modify(s, p, name=name, kind=kind):
                j = _joint(s, name)
                if kind == "damping":
                    j.damping = [float(p.value[0]), 0.0, 0.0]
                else:
                    setattr(j, kind, float(p.value[0]))
            params.add(sysid.Parameter(f"{kind}_{name}", base[kind][i], 0.0, upper[kind][i], modifier=modify))
    if "payload" in kinds:
        # one parameter, [mass, its first moment m c (x, y, z)]: the payload's weight is linear in these (in
        # mass and centre it is a product); its modifier places the whole body, at c = m c / m (estimates_of)
        def payload(s, p):
            mass = float(p.value[0])
            com = np.clip(np.asarray(p.value[1:], float) / max(mass, 1e-6), -COM_MAX, COM_MAX)
            _set_payload(s, robot, mass, com)
        m0 = base["payload_mass"][0]
        moment = MASS_MAX * COM_MAX
        params.add(sysid.Parameter("payload", [m0, *(m0 * base["payload_com"])],
                                   [0.0, -moment, -moment, -moment], [MASS_MAX, moment, moment, moment],
                                   modifier=payload))
    if "delay" in kinds:  # not a model parameter: the rollout shifts the torques (Windows.rollout)
        params.add(sysid.Parameter("delay_ms", base["delay_ms"][0], 0.0, DELAY_MAX_MS))
    return Problem(robot, spec, params, tuple(kinds), base)


# ------------------------------------------------------------------------------ windows and their rollout


@dataclass
class Windows:
    """One log cut into windows of ``w`` samples, each rolled out from its logged first state."""

    record: Record
    starts: np.ndarray  # sample index of each window's first state
    w: int  # samples per window (periods)
    sub: int  # physics steps per period
    pre: int  # periods of torque before a window's start that a delay may pull in
    initial: np.ndarray  # (W, nstate) mjSTATE_FULLPHYSICS
    seq: ModelSequences | None = None  # its sysid entry (the report's sequence)
    measured: TimeSeries | None = None  # q, dq at the windows' samples
    scale: np.ndarray = field(default_factory=lambda: np.ones(0))  # per column of ``measured``
    times: np.ndarray = field(default_factory=lambda: np.zeros(0))  # the rollout's step times

    @property
    def steps(self) -> int:
        return self.w * self.sub

    def controls(self, delay_s: float) -> np.ndarray:
        """(W, steps, nq): each window's torques at its physics steps, ``delay_s`` later than logged (linear
        between the steps: the delay is a continuous parameter)."""
        from mujoco import sysid

        r, sub, pre = self.record, self.sub, self.pre
        out = np.empty((len(self.starts), self.steps, r.tau.shape[1]))
        rel = np.arange(self.steps) * r.dt - delay_s
        grid = np.arange(-pre * sub, self.steps) * r.dt  # the held torques at every step from pre periods back
        for i, a in enumerate(self.starts):
            rows = r.tau[a + 1 + np.floor_divide(np.arange(-pre * sub, self.steps), sub)]
            out[i] = sysid.TimeSeries(grid, rows).interpolate(rel)
        return out

    def rollout(self, **kw):
        """sysid's CustomRolloutFn: the windows under each candidate model, as one trajectory per model."""
        from mujoco import sysid

        models, datas, param_dicts = kw["models"], kw["datas"], kw["param_dicts"]
        out = []
        nw = len(self.starts)
        batch_models, batch_states, batch_controls = [], [], []
        for model, p in zip(models, param_dicts):
            delay = float(p["delay_ms"].value[0]) / 1e3 if "delay_ms" in p else 0.0
            batch_models += [model] * nw
            batch_states.append(self.initial)
            batch_controls.append(self.controls(delay))
        controls = np.concatenate(batch_controls)
        # sysid_rollout drops a control signal's last row (no state measures its effect): one more, unused
        t = np.arange(self.steps + 1) * self.record.dt
        ts = [sysid.TimeSeries(t, np.vstack([c, c[-1:]])) for c in controls]
        trajs = sysid.sysid_rollout(batch_models, datas, ts, np.concatenate(batch_states),
                                    kw["rollout_signal_mapping"], kw["rollout_state_mapping"], kw["ctrl_mapping"])
        for i, model in enumerate(models):
            rows = np.concatenate([tr.state.data for tr in trajs[i * nw:(i + 1) * nw]])
            rows[:, 0] = self.times
            out.append(sysid.SystemTrajectory(model=model, control=ts[i * nw], initial_state=self.initial[0],
                                              sensordata=sysid.TimeSeries(self.times, np.zeros((len(self.times), 0)),
                                                                          kw["rollout_signal_mapping"]),
                                              state=sysid.TimeSeries(self.times, rows, kw["rollout_state_mapping"])))
        return out

    def residual(self, params, pred, measured, model, return_pred_all, state=None):
        """sysid's ModifyResidualFn: logged less rolled-out q and dq at the logged samples, each over the log's
        spread of that signal (sysid's default divides by the column's norm, which a joint held still makes 0)."""
        from mujoco import sysid

        n = self.record.q.shape[1]  # hinges only (harness.model.robots): qpos and qvel are n wide each
        rolled = sysid.TimeSeries(state[:, 0], state[:, 1:1 + 2 * n]).resample(self.measured.times)
        res = sysid.weighted_diff(predicted_data=rolled.data, measured_data=self.measured.data) / self.scale
        return res, sysid.TimeSeries(self.measured.times, rolled.data, self.measured.signal_mapping), self.measured


def windows_of(record: Record, model: mujoco.MjModel, window_s: float) -> Windows | None:
    """The log's windows: ``window_s`` of contiguous samples each (none across a gap), one after another,
    each with the torques of ``pre`` periods before it for the delay; None when not one fits."""
    from mujoco import sysid

    sub = round(record.period / record.dt)
    if sub < 1 or abs(sub * record.dt - record.period) > 1e-9:
        raise LogError(f"{record.path}: the sampling period {record.period:g} s is not a whole number of physics "
                       f"steps of {record.dt:g} s")
    w = max(2, round(window_s / record.period))
    pre = max(1, math.ceil(DELAY_MAX_MS * 1e-3 / record.period - 1e-9))
    gaps = np.flatnonzero(np.diff(record.k) != 1)
    runs = np.split(np.arange(len(record.k)), gaps + 1)
    starts = []
    for run in runs:
        a = run[0] + pre  # the first window's torques from pre periods back are in the log
        while a + w <= run[-1]:
            starts.append(a)
            a += w
    if not starts:
        return None
    starts = np.asarray(starts)
    n = record.q.shape[1]
    initial = np.stack([sysid.create_initial_state(model, record.q[a], record.dq[a]) for a in starts])
    for a, s in zip(starts, initial):
        s[0] = record.k[a] * record.period  # the state's time: the rollout's times follow it
    win = Windows(record, starts, w, sub, pre, initial)
    steps = np.arange(1, win.steps + 1)
    win.times = np.concatenate([record.k[a] * record.period + steps * record.dt for a in starts])
    samples = np.concatenate([np.arange(a + 1, a + w + 1) for a in starts])
    joints = [model.joint(i).name for i in range(n)]
    names = [f"{j}_qpos" for j in joints] + [f"{j}_qvel" for j in joints]
    q, dq = record.q[samples], record.dq[samples]
    win.measured = sysid.TimeSeries.from_names(record.k[samples] * record.period, np.hstack([q, dq]), model, names)
    spread_q = max(float(np.sqrt(np.mean((q - q.mean(axis=0)) ** 2))), MIN_SPREAD)
    spread_dq = max(float(np.sqrt(np.mean(dq ** 2))), MIN_SPREAD)
    win.scale = np.array([spread_q] * n + [spread_dq] * n)
    return win


# ------------------------------------------------------------------------------ the fit


@dataclass
class Estimate:
    name: str
    value: float
    half: float  # half-width of the 95 % interval (inf: not identified)
    lo: float  # the bounds
    hi: float
    start: float

    @property
    def rounded(self) -> float:
        return _round(self.value)

    @property
    def interval(self) -> list[float]:
        """The 95 % interval within the bounds, rounded as the output file has it."""
        return [_round(max(self.value - self.half, self.lo)), _round(min(self.value + self.half, self.hi))]

    @property
    def identified(self) -> bool:
        return bool(np.isfinite(self.half)) and 2 * self.half <= self.hi - self.lo

    @property
    def why(self) -> str:
        if not np.isfinite(self.half):
            return "the data do not excite it (singular covariance)"
        return f"its 95 % interval +-{self.half:.3g} is wider than its bounds [{self.lo:g}, {self.hi:g}]"


@dataclass
class Calibration:
    robot: Robot
    kinds: tuple[str, ...]
    estimates: dict[str, Estimate]
    base: dict[str, np.ndarray]
    fitted_from: list[str]
    validated_on: list[str]
    rms_fit: tuple[float, float]  # (before, after): q rollout error, rad
    rms_val: tuple[float, float] | None
    iterations: int
    report: object = None  # the sysid ReportBuilder

    def dynamics(self) -> tuple[Dynamics, list[str]]:
        """The dynamics block of what was identified, and a line per parameter that was not."""
        e, notes = self.estimates, []
        out: dict = {}
        intervals: dict = {}
        for kind in ("armature", "damping", "frictionloss"):
            if kind not in self.kinds:
                continue
            values, ivs, any_ok = [], [], False
            for i, j in enumerate(self.robot.joint_names):
                est = e[f"{kind}_{j}"]
                if est.identified:
                    values.append(_round(est.value))
                    ivs.append(est.interval)
                    any_ok = True
                else:
                    values.append(_round(float(self.base[kind][i])))
                    ivs.append(None)
                    notes.append(f"{kind} of {j} not identified, {est.why}: the description's {values[-1]:g} kept")
            if any_ok:
                out[kind], intervals[kind] = values, ivs
        if "payload" in self.kinds:
            mass = e["payload_mass"]
            if not mass.identified:
                notes.append(f"payload not identified, {mass.why}: left out")
            else:
                com, civ = [], []
                for a in AXES:
                    est = e[f"payload_com_{a}"]
                    if est.identified:
                        com.append(_round(est.value))
                        civ.append(est.interval)
                    else:
                        com.append(0.0)
                        civ.append(None)
                        notes.append(f"payload com {a} not identified, {est.why}: 0 (at the site) kept")
                out["payload"] = {"mass": _round(mass.value), "com": com}
                intervals["payload_mass"] = mass.interval
                intervals["payload_com"] = civ
        if "delay" in self.kinds:
            d = e["delay_ms"]
            if d.identified:
                out["delay_ms"] = _round(d.value)
                intervals["delay_ms"] = d.interval
            else:
                notes.append(f"delay not identified, {d.why}: left out")
        return Dynamics(**out, intervals=intervals, fitted_from=self.fitted_from), notes


def _round(v: float) -> float:
    """Five significant digits, and nothing below a micro-unit (a fit's 1e-16 is a zero)."""
    return float(f"{round(v, 6):.5g}") + 0.0


def _rms_q(residual_fn, x, params, windows: list[Windows]) -> float:
    """RMS of the windows' joint position error (rad) at ``x``: the residuals are normalized, so from the
    predictions."""
    _, preds, records = residual_fn(x, params, return_pred_all=True)
    n = windows[0].record.q.shape[1]
    err = [(p[0].data[:, :n] - r[0].data[:, :n]).ravel() for p, r in zip(preds, records)]
    e = np.concatenate(err)
    return float(np.sqrt(np.mean(e ** 2)))


def intervals(residuals: list[np.ndarray], jac: np.ndarray) -> np.ndarray:
    """Each parameter's 95 % half-width (sysid.calculate_intervals), inf for one that does not move the
    residual at all (a payload's centre when its mass is 0): such a column makes the covariance singular,
    and sysid then gives inf to parameters the data determine well too (measured: a joint's damping and the
    delay, on an arm without a payload)."""
    from mujoco import sysid

    half = np.full(jac.shape[1], np.inf)
    if not np.all(np.isfinite(jac)):
        return half
    norms = np.linalg.norm(jac, axis=0)
    live = norms > DEAD_COLUMN * norms.max() if norms.max() > 0 else np.zeros(len(norms), bool)
    if live.any():
        try:
            _, half[live] = sysid.calculate_intervals(residuals, jac[:, live])
        except np.linalg.LinAlgError:  # no covariance at all: nothing is identified
            pass
    return half


def estimates_of(names: list[str], x, half, lo, hi, x0) -> dict[str, Estimate]:
    """The estimates by name; the payload's first moment turned into its centre, c = (m c) / m, its interval
    the moment's over the mass (the mass's own uncertainty left out: it is the better determined)."""
    out = {}
    for i, raw in enumerate(names):
        name = PAYLOAD_NAMES.get(raw, raw)
        out[name] = Estimate(name, float(x[i]), float(half[i]), float(lo[i]), float(hi[i]), float(x0[i]))
    mass = out.get("payload_mass")
    if mass is not None:
        for a in AXES:
            e = out[f"payload_com_{a}"]
            light = mass.value <= 1e-6
            out[e.name] = Estimate(e.name, 0.0 if light else e.value / mass.value,
                                   math.inf if light else e.half / mass.value, -COM_MAX, COM_MAX,
                                   e.start / mass.start if mass.start > 0 else 0.0)
    return out


def _windows(records: list[Record], model: mujoco.MjModel, window_s: float, what: str,
             say: Callable[[str], None]) -> list[Windows]:
    out = []
    for r in records:
        w = windows_of(r, model, window_s)
        if w is None:
            say(f"calibrate: {r.name}: shorter than one {window_s:g} s window without a gap, left out")
            continue
        out.append(w)
    if not out:
        raise LogError(f"no {what} log holds a {window_s:g} s window of contiguous states")
    return out


def _residual_over(windows: list[Windows], build: Callable, n_threads: int) -> Callable:
    """sysid's residual function over ``windows``: per window, its residual, predictions and measurements."""
    from mujoco import sysid

    def residual_fn(x, params, return_pred_all=False):
        res, preds, recs = [], [], []
        for w in windows:
            r, p, m = sysid.model_residual(x, params, build, w.seq.measured_rollout[0],
                                           modify_residual=w.residual, custom_rollout=w.rollout,
                                           n_threads=n_threads, return_pred_all=return_pred_all)
            res.append(r)
            preds.append(p)
            recs.append(m)
        return res, preds, recs
    return residual_fn


def _jacobian_at(fit_fn: Callable, x: np.ndarray, params, residuals: list[np.ndarray]) -> np.ndarray:
    """The residual's Jacobian at the optimum itself (the optimizer's last one may be of the point before):
    MuJoCo's finite differences within the bounds."""
    from mujoco import minimize as mjmin

    lo, hi = params.get_bounds()

    def flat(xx):
        r, _, _ = fit_fn(xx, params)
        return np.concatenate(r)

    r0 = np.concatenate(residuals).reshape(-1, 1)
    jac = mjmin.jacobian_fd(residual=flat, x=x.reshape(-1, 1), r=r0, eps=np.finfo(float).eps ** 0.5, n_res=0,
                            bounds=[lo.reshape(-1, 1), hi.reshape(-1, 1)])[0]
    params.update_from_vector(x)  # the differences moved it
    return np.asarray(jac, dtype=float)


def _rollout_errors(stage: str, x, params, fit_fn, fit_w, val_fn, val_w,
                    say: Callable[[str], None]) -> tuple[float, float | None]:
    """The q rollout error on the fitting and the validation windows at ``x``, said in a line."""
    on_fit = _rms_q(fit_fn, x, params, fit_w)
    on_val = _rms_q(val_fn, x, params, val_w) if val_w else None
    say(f"calibrate: {stage}: rollout error {on_fit * 1e3:.3g} mrad rms on the fitting logs"
        + (f", {on_val * 1e3:.3g} mrad on the validation logs" if val_w else ""))
    return on_fit, on_val


def fit(fit_records: list[Record], val_records: list[Record], robot: Robot, kinds: Sequence[str], *,
        window_s: float = WINDOW_S, say: Callable[[str], None] = lambda s: None, report: bool = True,
        max_iters: int = MAX_ITERS) -> Calibration:
    from mujoco import sysid

    logging.getLogger("absl").setLevel(logging.ERROR)  # sysid's own warnings: the lines below say what counts
    dt, channel = fit_records[0].dt, fit_records[0].channel
    if any(abs(r.dt - dt) > 1e-12 or r.channel != channel for r in fit_records + val_records):
        raise LogError(f"the logs differ in their physics rate or their channel ({wire.STATE} or {wire.STATE_RAW}): "
                       "calibrate them separately")
    prob = problem(robot, kinds, dt, gravcomp=channel == wire.STATE_RAW)
    model0 = prob.spec.compile()
    fit_w = _windows(fit_records, model0, window_s, "fitting", say)
    val_w = _windows(val_records, model0, window_s, "validation", say) if val_records else []

    def build(params, spec=None):  # model_residual passes the parameters, the report the spec too
        return sysid.apply_param_modifiers(params, prob.spec if spec is None else spec)

    for w in fit_w + val_w:
        ctrl = sysid.TimeSeries(w.record.k * w.record.period, w.record.tau)
        w.seq = sysid.ModelSequences(w.record.name, prob.spec, w.record.name, w.initial[0], ctrl, w.measured,
                                     allow_missing_sensors=True)
    n_threads = max(1, min(os.cpu_count() or 1, 4))
    fit_fn, val_fn = _residual_over(fit_w, build, n_threads), _residual_over(val_w, build, n_threads)
    params = prob.params
    params.move_off_bounds()  # a start on a bound (no armature, no payload) can stall there
    x0 = params.as_vector()
    n_windows = sum(len(w.starts) for w in fit_w)
    say(f"calibrate: {robot.name}: {params.size} parameters ({', '.join(prob.kinds)}) on {len(fit_w)} fitting "
        f"log(s), {n_windows} windows of {window_s:g} s; {len(val_w)} validation log(s)")
    before = _rollout_errors("start", x0, params, fit_fn, fit_w, val_fn, val_w, say)
    iterations = [0]

    def progress(trace) -> None:
        iterations[0] = len(trace)
        say(f"calibrate: iteration {len(trace)}: objective {float(trace[-1].objective):.4g}")

    with open(os.devnull, "w") as quiet:  # its own per-iteration table: progress() says it in a line
        opt_params, result = sysid.optimize(params, fit_fn, optimizer="mujoco", verbose=False, max_iters=max_iters,
                                            iter_callback=progress, output=quiet)
    x = opt_params.as_vector()
    residuals, _, _ = fit_fn(x, opt_params)
    jac = _jacobian_at(fit_fn, x, opt_params, residuals)
    half = intervals(residuals, jac)
    after = _rollout_errors("fitted", x, opt_params, fit_fn, fit_w, val_fn, val_w, say)
    lo, hi = opt_params.get_bounds()
    estimates = estimates_of(opt_params.get_non_frozen_parameter_names(), x, half, lo, hi, x0)
    cal = Calibration(robot, prob.kinds, estimates, prob.base, [str(r.path) for r in fit_records],
                      [str(r.path) for r in val_records], (before[0], after[0]),
                      (before[1], after[1]) if val_w else None, iterations[0])
    if report:
        initial = params.copy()
        initial.update_from_vector(x0)
        result.jac = jac
        # the objective's trace, not every parameter's path: plotly's subplots for those took 7 s of each of the
        # report's two builds (default_report's own and save's)
        result.extras = {"objective": result.extras.get("objective")}
        cal.report = sysid.default_report([w.seq for w in fit_w], initial, opt_params, fit_fn, result,
                                          title=f"hil calibrate: {robot.name}", build_model=build,
                                          generate_videos=False)
    return cal


# ------------------------------------------------------------------------------ the command


def parse_kinds(text: str | None) -> tuple[str, ...]:
    if not text:
        return KINDS
    kinds = tuple(k.strip() for k in text.split(",") if k.strip())
    bad = [k for k in kinds if k not in KINDS]
    if bad or not kinds:
        raise ModelError(f"--params: {', '.join(bad) or '(none)'} not among {', '.join(KINDS)}")
    return kinds


def split(paths: list[Path], validate: list[Path] | None) -> tuple[list[Path], list[Path]]:
    """Fitting and validation logs: ``validate`` if given, else every other log (the second, fourth, ...)
    validates; a single log is split in time instead (``calibrate``)."""
    if validate:
        return paths, validate
    if len(paths) == 1:
        return paths, []
    return paths[0::2], paths[1::2]


def output_mapping(robot_spec: RobotSpec | str, out: Path, dynamics: Dynamics) -> dict:
    """The robot file to write: the --robot's own mapping (or ``file:`` the arm) with the fitted dynamics."""
    held: dict = {}
    if isinstance(robot_spec, str) and not is_robot_path(robot_spec):
        data: dict = {"file": robot_spec}
    else:
        rf = robot_file(robot_spec)
        data = rf.model_dump(exclude_defaults=True, exclude={"dynamics"})
        if is_robot_path(rf.file):
            data["file"] = str(Path(rf.file).resolve())
        if rf.dynamics is not None:  # a recalibration: what it did not fit again stays as it was
            held = rf.dynamics.model_dump(exclude_defaults=True)
    name = out.stem if re.fullmatch(r"[A-Za-z0-9_.-]+", out.stem) else None
    if name:
        data["name"] = name
    new = dynamics.model_dump(exclude_defaults=True)
    merged = {k: v for k, v in held.items() if k not in ("intervals", "fitted_from")}
    merged.update({k: v for k, v in new.items() if k not in ("intervals", "fitted_from")})
    intervals = {**held.get("intervals", {}), **new.get("intervals", {})}
    if intervals:
        merged["intervals"] = intervals
    merged["fitted_from"] = list(dict.fromkeys([*new.get("fitted_from", []), *held.get("fitted_from", [])]))
    data["dynamics"] = merged
    return data


def calibrate(logs: Sequence[str | Path], robot_spec: str, out: str | Path, *, params: str | None = None,
              validate: Sequence[str | Path] | None = None, window_s: float = WINDOW_S,
              say: Callable[[str], None] = lambda s: None) -> Calibration:
    """``hil calibrate``: fit, write ``out`` (a robot mapping) and the report beside it (``.report.html``)."""
    kinds = parse_kinds(params)
    if not (math.isfinite(window_s) and 0 < window_s <= MAX_WINDOW_S):
        raise ModelError(f"--window {window_s:g}: a rollout window is a length in seconds in (0, {MAX_WINDOW_S:g}]")
    out = Path(out)
    if out.suffix.lower() not in (".yaml", ".yml"):
        raise ModelError(f"--out {out}: a robot mapping file ends in .yaml")
    robot = load_robot(robot_spec)
    fit_paths, val_paths = split(log_paths(logs), log_paths(validate) if validate else None)
    say(f"calibrate: reading {len(fit_paths) + len(val_paths)} log(s)")
    bodies = base_arm(robot_spec)
    fit_records = [read_record(p, robot, bodies, say) for p in fit_paths]
    val_records = [read_record(p, robot, bodies, say) for p in val_paths]
    if not val_records:  # one log, no --validate: its last part validates
        r = fit_records[0]
        fit_records = [r.part(0.0, 1 - VALIDATION_FRACTION, r.name)]
        val_records = [r.part(1 - VALIDATION_FRACTION, 1.0, f"{r.name} (last {VALIDATION_FRACTION:.0%})")]
    cal = fit(fit_records, val_records, robot, kinds, window_s=window_s, say=say)
    dyn, notes = cal.dynamics()
    for line in notes:
        say(f"calibrate: {line}")
    data = output_mapping(robot_spec, out, dyn)
    head = [f"# {robot.name} as calibrated by hil calibrate from {len(fit_records)} log(s) ({', '.join(cal.kinds)})",
            f"# rollout error ({window_s:g} s windows, rms of q): fitting logs {cal.rms_fit[0] * 1e3:.3g} -> "
            f"{cal.rms_fit[1] * 1e3:.3g} mrad"]
    if cal.rms_val:
        head.append(f"# validation logs ({len(val_records)}): {cal.rms_val[0] * 1e3:.3g} -> "
                    f"{cal.rms_val[1] * 1e3:.3g} mrad")
    head += [f"# {line}" for line in notes]
    text = "\n".join(head) + "\n" + yaml.safe_dump(data, sort_keys=False, default_flow_style=None)
    out.parent.mkdir(parents=True, exist_ok=True)
    # written beside the output and loaded as every process will load it before it takes the output's name
    tmp = out.with_name(f".{out.stem}.tmp{out.suffix}")
    try:
        tmp.write_text(text)
        load_robot(str(tmp))
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)
    if cal.report is not None:
        report = report_path(out)
        cal.report.save(str(report))
        say(f"calibrate: report {report}")
    say(f"calibrate: wrote {out}")
    return cal


def report_path(out: Path) -> Path:
    """The HTML report beside the output: ROBOT_lab.yaml -> ROBOT_lab.report.html."""
    return out.with_name(out.stem + ".report.html")
