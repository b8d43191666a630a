"""Two runs of one scenario side by side, and an arm's log replayed open loop through the sim.

``compare_logs(a, b)``: two logs of one scenario (sim and arm, two arms, two commits), aligned by state
number (a state's seq is its control step on both plants), give per joint the RMS and the largest
difference of q, dq and the torque in force (state ``effort``), the end effector's difference (forward
kinematics of each log's own robot), and each check's and criterion's verdict on both, judged by
``check_log`` exactly as ``hil check`` judges each log. A rule's verdict is pass, fail or skip; a
criterion's is its grade (SUCCESS, ACCEPTABLE, FAILURE): a criterion that is SUCCESS on one plant and
ACCEPTABLE on the other is a verdict that did not carry over.

Two logs are of one scenario when their effective scenarios have the same path, duration and control
rate (plant, clock, controller settings and disturbances may differ: that is what is compared), and of
one robot when their arms drive the same joints by name; else ``LogError``.

``replay_errors(log, robot)``: the torques the arm was given, replayed open loop through MuJoCo with
``robot``'s model from logged states along the log; the joint error after each horizon (0.1, 0.5, 1 s)
is how far the model's dynamics are from the arm's: a calibration's figure of merit. The torque over
one row's interval is the next row's (a state's ``effort`` is the torque in force while the arm moved to
it: the plant reports what it applied, as the Koopman loader reads it). The bridge's 1 kHz ``state_raw``
is used when the log has it: its ``effort`` is the robot's ``tau_J_d``, gravity excluded (the arm
compensates its own and that of the load it was told of), so the replayed model's gravity at the pose the
cycle's command was written from is added back: the arm cancels the weight of the arm and the load it
knows, so only their inertia is left to tell models apart (a load the arm does not compensate would have to
be in the model's gravity and not in the arm's: not what franka-sim and a configured FR3 do).
At the control rate the torque of an interval switches from the one the state before saw in force to the
next state's where the plant's applied-command report says (a command delay, injected latency): exact for
the sim plant in lockstep, to a physics step on a realtime one; two switches inside one period are not in
the log, which is what ``state_raw`` is for.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import mujoco
import numpy as np

from harness.contract import wire
from harness.contract.errors import LogError
from harness.contract.scenario import Scenario
from harness.evaluate.checks import check_log, scenario_of
from harness.evaluate.metrics import applied_commands, pair_states_references
from harness.evaluate.verdict import SKIP, Check
from harness.log.reader import RunLog, StateSeries
from harness.model.dynamics import ee_position, gravity, pin_robot
from harness.model.robots import Robot, load_robot, mujoco_model

QUANTITIES = (("q", "rad"), ("dq", "rad/s"), ("tau", "Nm"))
HORIZONS_S = (0.1, 0.5, 1.0)


# ------------------------------------------------------------------ reading a log for comparison


@dataclass
class Side:
    """One log as compared: its effective scenario, its own robot and its verdicts."""

    log: RunLog
    scenario: Scenario
    robot: Robot
    checks: list[Check]

    @property
    def label(self) -> str:
        s = self.scenario
        return f"{self.log.path.parent.name or self.log.path.stem} ({s.plant}, {s.clock}, {self.robot.name})"


def _scenario(log: RunLog) -> Scenario:
    try:
        return scenario_of(log)
    except ValueError as exc:
        raise LogError(str(exc)) from None


def _needs_states(log: RunLog, what: str = "state") -> None:
    if len(log.states) == 0:
        raise LogError(f"{log.path}: no {what} channel (no states in the log): nothing to compare")


def _robot_of(log: RunLog, scenario: Scenario) -> Robot:
    robot = load_robot(scenario.robot)
    names = log.states.names
    if names and tuple(names) != robot.joint_names:
        raise LogError(f"{log.path}: its states name joints {list(names)}, its robot {robot.name} "
                       f"{list(robot.joint_names)}")
    return robot


def log_robot(log: RunLog) -> Robot:
    """The robot of ``log``'s effective scenario; LogError for a log without one, or without states."""
    scenario = _scenario(log)
    if len(log.states) == 0 and len(log.states_raw) == 0:
        raise LogError(f"{log.path}: no state or state_raw channel (no states in the log): nothing to replay")
    return _robot_of(log, scenario)


def same_robot(a_path, a: Robot, b_path, b: Robot) -> None:
    """LogError unless ``a`` and ``b`` drive the same joints (by name, in order)."""
    if a.joint_names != b.joint_names:
        raise LogError(f"{a_path} and {b_path}: different robots: {a.name} drives {a.nq} joints "
                       f"{list(a.joint_names)}, {b.name} {b.nq} joints {list(b.joint_names)}")


def same_scenario(a_path, a: Scenario, b_path, b: Scenario) -> None:
    """LogError unless ``a`` and ``b`` are one scenario: the same path, duration and control rate."""
    for name, va, vb in (("path", a.path.model_dump(mode="json"), b.path.model_dump(mode="json")),
                         ("duration_s", a.duration_s, b.duration_s),
                         ("control_rate_hz", a.control_rate_hz, b.control_rate_hz)):
        if va != vb:
            raise LogError(f"{a_path} and {b_path}: not runs of one scenario: {name} {va} vs {vb}")


# ------------------------------------------------------------------ two runs side by side


@dataclass
class Difference:
    """B - A of one quantity over the aligned states, per joint."""

    name: str
    unit: str
    rms: np.ndarray  # (nq,)
    max: np.ndarray  # (nq,) largest |B - A|
    at_s: np.ndarray  # (nq,) run time of each joint's largest

    @property
    def worst(self) -> int:
        return int(np.argmax(self.max)) if self.max.size else 0


@dataclass
class VerdictPair:
    name: str
    a: str  # PASS, FAIL, SKIP; a criterion's grade
    b: str
    check_a: Check | None
    check_b: Check | None

    @property
    def agree(self) -> bool:
        return self.a == self.b


@dataclass
class Comparison:
    a: Side
    b: Side
    seq: np.ndarray  # aligned state numbers
    t_s: np.ndarray  # their run time (seq / control rate)
    diffs: dict[str, Difference]
    ee_a: np.ndarray  # (N, 3) forward kinematics of A's robot at A's q
    ee_b: np.ndarray
    ee_ref: np.ndarray  # (N, 3) the reference A's controller used at those states (NaN where none)
    verdicts: list[VerdictPair]
    q_diff: np.ndarray  # (N, nq) B - A joint positions, rad
    only_a: int = 0  # states in A without a partner in B
    only_b: int = 0

    @property
    def ee_diff(self) -> np.ndarray:
        return np.linalg.norm(self.ee_b - self.ee_a, axis=1)

    @property
    def disagreements(self) -> list[VerdictPair]:
        return [v for v in self.verdicts if not v.agree]

    @property
    def agree(self) -> bool:
        return not self.disagreements


def verdict_word(c: Check | None) -> str:
    """A rule's verdict, a criterion's grade (what ``Check.line`` prints first); '-' when not judged."""
    if c is None:
        return "-"
    if c.expected:
        return (c.grade or SKIP).upper()
    return c.verdict.upper()


def _by_seq(st: StateSeries) -> dict[int, int]:
    out: dict[int, int] = {}
    for i, s in enumerate(st.seq.tolist()):
        out[s] = i  # a repeated seq: the last copy, as the metrics pair them
    return out


def _difference(name: str, unit: str, a: np.ndarray, b: np.ndarray, t: np.ndarray) -> Difference:
    d = b - a
    if not len(d):
        z = np.zeros(a.shape[1] if a.ndim == 2 else 0)
        return Difference(name, unit, z, z, z)
    absd = np.abs(d)
    i = np.argmax(absd, axis=0)
    return Difference(name, unit, np.sqrt(np.mean(d**2, axis=0)), absd.max(axis=0), t[i])


def _verdicts(a: list[Check], b: list[Check]) -> list[VerdictPair]:
    ca, cb = {c.name: c for c in a}, {c.name: c for c in b}
    names = [c.name for c in a] + [c.name for c in b if c.name not in ca]
    return [VerdictPair(n, verdict_word(ca.get(n)), verdict_word(cb.get(n)), ca.get(n), cb.get(n)) for n in names]


def compare_logs(log_a: RunLog, log_b: RunLog) -> Comparison:
    """A and B side by side; LogError for logs that are not two runs of one scenario on one robot."""
    sa, sb = _scenario(log_a), _scenario(log_b)
    same_scenario(log_a.path, sa, log_b.path, sb)
    _needs_states(log_a)
    _needs_states(log_b)
    ra, rb = _robot_of(log_a, sa), _robot_of(log_b, sb)
    same_robot(log_a.path, ra, log_b.path, rb)
    a = Side(log_a, sa, ra, check_log(log_a, scenario=sa, robot=ra))
    b = Side(log_b, sb, rb, check_log(log_b, scenario=sb, robot=rb))

    ia, ib = _by_seq(log_a.states), _by_seq(log_b.states)
    seq = np.array(sorted(set(ia) & set(ib)), dtype=np.int64)
    xa = np.array([ia[s] for s in seq.tolist()], dtype=np.int64)
    xb = np.array([ib[s] for s in seq.tolist()], dtype=np.int64)
    t = seq / sa.control_rate_hz
    sta, stb = log_a.states, log_b.states
    diffs = {name: _difference(name, unit, getattr(sta, attr)[xa], getattr(stb, attr)[xb], t)
             for (name, unit), attr in zip(QUANTITIES, ("q", "dq", "effort"))}
    pa, pb = pin_robot(ra), pin_robot(rb)
    ee_a = np.array([ee_position(pa, q) for q in sta.q[xa]]).reshape(-1, 3)
    ee_b = np.array([ee_position(pb, q) for q in stb.q[xb]]).reshape(-1, 3)
    ee_ref = np.full((len(seq), 3), np.nan)
    si, ri = pair_states_references(log_a)
    ref_of = {int(sta.seq[i]): log_a.references.ee[j] for i, j in zip(si.tolist(), ri.tolist())}
    for k, s in enumerate(seq.tolist()):
        if s in ref_of:
            ee_ref[k] = ref_of[s]
    return Comparison(a, b, seq, t, diffs, ee_a, ee_b, ee_ref, _verdicts(a.checks, b.checks),
                      stb.q[xb] - sta.q[xa] if len(seq) else np.zeros((0, ra.nq)), only_a=len(ia) - len(seq), only_b=len(ib) - len(seq))


# ------------------------------------------------------------------ replay through the sim


@dataclass
class Replay:
    """Open-loop replay errors: per horizon, per joint, the median and 95th percentile of |q_sim - q_log|
    over the start states that had that much log left; and the median error over every step to the longest."""

    robot: Robot
    source: str  # "state_raw" or "state"
    dt_s: float  # one row's interval
    starts: int
    horizons_s: tuple[float, ...]
    median: np.ndarray  # (len(horizons), nq) rad; NaN where no start reached the horizon
    p95: np.ndarray
    counts: tuple[int, ...]  # starts that reached each horizon
    curve_t: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (M,) s after the start
    curve_median: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (M, nq) rad
    curve_p95: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))


@dataclass
class ReplayRows:
    """What a replay drives the model with: per row its seq, q, dq, and the torque in force while the arm
    moved to it (gravity included), which took over ``switch_s`` after the row before (0: the whole interval)."""

    source: str  # state_raw or state
    dt_s: float  # one row's interval
    seq: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    switch_s: np.ndarray


def replay_rows(log: RunLog, held: Robot, scenario: Scenario) -> ReplayRows:
    """The rows to replay; ``held``: the arm the run drove (its robot), whose gravity, the links' and its
    configured payload's, the arm itself added to ``state_raw``'s tau_J_d (a payload it was not told of weighs
    on the replayed model as on the arm)."""
    if len(log.states_raw) > 1:
        st, source = log.states_raw, wire.STATE_RAW
        # one robot cycle: on the robot's own clock where the samples carry it (an arm or emulator slower than
        # real time stretches the wall clock's), else the stamps' median interval
        clock = st.robot_time_ns if len(st.robot_time_ns) and (st.robot_time_ns >= 0).all() else st.stamp_ns
        dt = float(np.median(np.diff(np.sort(clock)))) / 1e9
        tau = st.effort  # tau_J_d: the arm adds its gravity (below)
    else:
        st, source = log.states, wire.STATE
        dt = 1.0 / scenario.control_rate_hz
        tau = st.effort
    order = np.argsort(st.seq, kind="stable")
    seq = st.seq[order]
    keep = np.ones(len(seq), bool)
    keep[:-1] = seq[1:] != seq[:-1]  # a repeated seq: the last copy
    order = order[keep]
    stamps = st.stamp_ns[order]
    q, tau = st.q[order], tau[order]
    if source == wire.STATE_RAW:  # the arm's own gravity at the pose each cycle's command was written from
        pr = pin_robot(held)
        g = np.array([gravity(pr, x) for x in q])
        tau = tau + np.vstack([g[:1], g[:-1]])
    switch = np.zeros(len(order))
    if source == wire.STATE:
        # a command takes effect inside a period (a command delay, the link's latency): the plant reports when
        # (applied_at); the torque before it is the one the previous state saw in force. The last report in
        # [t_k, t_k+1) is the switch of that interval (earlier ones in it are lost at this rate)
        at = np.sort(applied_commands(log).at_ns)
        if len(at) and len(stamps) > 1:
            last = np.searchsorted(at, stamps[1:], side="left") - 1  # the last report before t_k+1
            ok = (last >= 0) & (at[np.maximum(last, 0)] >= stamps[:-1])
            switch[1:][ok] = (at[last[ok]] - stamps[:-1][ok]) / 1e9
    return ReplayRows(source, dt, st.seq[order], q, st.dq[order], tau, switch)


def replay_errors(log: RunLog, robot: Robot, *, horizons_s: tuple[float, ...] = HORIZONS_S, starts: int = 40,
                  physics_rate_hz: float | None = None) -> Replay:
    """Replay ``log``'s torques through ``robot``'s MuJoCo model from ``starts`` logged states spread along
    the log (each start's run must be gap free to its horizon). LogError for a log without states or
    scenario, or a robot of other joints."""
    scenario = _scenario(log)
    own = log_robot(log)
    same_robot(log.path, own, f"--robot {robot.name}", robot)
    rows = replay_rows(log, own, scenario)
    source, dt, seq, q, dq, tau = rows.source, rows.dt_s, rows.seq, rows.q, rows.dq, rows.tau
    rate = physics_rate_hz or scenario.physics_rate_hz
    sub = max(1, round(dt * rate))
    before = np.clip(np.round(rows.switch_s / (dt / sub)), 0, sub).astype(int)  # steps on the row before's torque
    model = mujoco_model(robot)
    model.opt.timestep = dt / sub
    data = mujoco.MjData(model)
    n, nq = len(seq), robot.nq
    steps = [max(1, round(h / dt)) for h in horizons_s]
    longest = max(steps)
    # a start's run ends at its first gap in seq: the torque of a missing row is unknown
    gap_after = np.flatnonzero(np.diff(seq) != 1)
    run_end = np.full(n, n - 1)
    for g in gap_after[::-1]:
        run_end[: g + 1] = g
    usable = np.flatnonzero(run_end - np.arange(n) >= steps[0])
    if not len(usable):
        raise LogError(f"{log.path}: no gap-free stretch of {source} {horizons_s[0]} s long to replay")
    picked = np.unique(usable[np.linspace(0, len(usable) - 1, min(starts, len(usable))).round().astype(int)])
    errs = np.full((len(picked), longest, nq), np.nan)
    for r, s in enumerate(picked.tolist()):
        mujoco.mj_resetData(model, data)
        data.qpos[:nq] = q[s]
        data.qvel[:nq] = dq[s]
        mujoco.mj_forward(model, data)
        for m in range(1, min(longest, run_end[s] - s) + 1):
            k = before[s + m]
            if k:
                data.ctrl[:nq] = tau[s + m - 1]
                mujoco.mj_step(model, data, k)
            if k < sub:
                data.ctrl[:nq] = tau[s + m]
                mujoco.mj_step(model, data, sub - k)
            errs[r, m - 1] = data.qpos[:nq] - q[s + m]
    absd = np.abs(errs)
    with warnings.catch_warnings():  # a horizon no start reached is NaN ("n/a" in the table), not a warning
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.array([np.nanmedian(absd[:, k - 1], axis=0) for k in steps])
        p95 = np.array([np.nanpercentile(absd[:, k - 1], 95, axis=0) for k in steps])
        curve_med = np.nanmedian(absd, axis=0)
        curve_p95 = np.nanpercentile(absd, 95, axis=0)
    counts = tuple(int(np.count_nonzero(np.isfinite(absd[:, k - 1, 0]))) for k in steps)
    return Replay(robot, source, dt, len(picked), tuple(horizons_s), med, p95, counts,
                  np.arange(1, longest + 1) * dt, curve_med, curve_p95)
