"""Properties of a run checked from its log alone (``hil check``, ``hil run``, ``hil suite``, pytest).

Each rule gives one ``LogCheck``: pass, fail (with the run time and the message
where it first failed) or skip (with the reason: no data, no limit known).

Rules and their limits:

- ``commands_finite``: every command effort is a finite number;
- ``torque_limits``: every command within the robot's ``tau_max`` (+ ``torque_margin_nm``);
- ``torque_rate``: |d tau / dt| between consecutive commands within ``robot.tau_rate_max``
  (or ``tau_rate_max_nm_s``; skipped when neither is known, e.g. the serial arms);
  dt is the stamp difference of the states the two commands answer;
- ``joint_limits``: every state position within ``[q_min, q_max]`` (+ ``joint_limit_margin_rad``);
- ``sequence``: state seq gaps equal at most the plant's injected state drops (its final status
  JSON), commands and references have no gaps, every state was answered (the last ones may be in
  flight when a realtime run ends);
- ``latency``: each applied command's state->torque latency within ``latency_deadline_ms``
  (default: the scenario's ``watchdog_ms``, the deadline the realtime watchdog enforces);
- ``observer_settling``: after each disturbance onset the estimate's disturbance stays within
  ``settle_tol_rel`` (floor ``settle_tol_abs``) of its target from ``settle_time_s`` on: the final
  value for a constant disturbance (joint_torque), else its ``settle_window_s`` moving average
  (``settle_time``); skipped when the log has no estimates (a controller without an observer);
- ``ee_rmse``: end-effector RMSE within ``ee_rmse_max_m`` (default: the scenario's checks).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from harness import wire
from harness.runlog import RunLog, read_log

Status = Literal["pass", "fail", "skip"]
_U32 = 1 << 32


class Rules(BaseModel):
    """Limits for the log checks; a YAML file of these fields is ``hil check --rules``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    torque_margin_nm: float = Field(0.0, ge=0)
    tau_rate_max_nm_s: float | None = Field(None, gt=0, description="overrides/supplies the robot's torque-rate limit")
    joint_limit_margin_rad: float = Field(0.0, ge=0)
    latency_deadline_ms: float | None = Field(None, gt=0, description="default: the scenario's watchdog_ms")
    settle_time_s: float = Field(1.0, gt=0)
    settle_tol_rel: float = Field(0.1, gt=0)
    settle_tol_abs: float = Field(0.5, ge=0, description="Nm; floor of the settling band")
    settle_window_s: float = Field(0.5, gt=0, description="moving-average window for disturbances that vary (harness.checks.settle_time)")
    ee_rmse_max_m: float | None = Field(None, gt=0, description="default: the scenario's checks.ee_rmse_max_m")
    skip: tuple[str, ...] = Field((), description="rule names not to run")


def load_rules(path: str | Path | None) -> Rules:
    if path is None:
        return Rules()
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
        return Rules.model_validate(data)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read: {exc.strerror}") from None
    except (yaml.YAMLError, ValidationError) as exc:
        raise ValueError(f"{path}: not valid rules: {exc}") from None


@dataclass
class LogCheck:
    name: str
    status: Status
    detail: str
    at_s: float | None = None  # run time of the first failure
    where: str | None = None  # the message of the first failure

    @property
    def passed(self) -> bool:
        return self.status != "fail"

    def line(self) -> str:
        head = f"{self.status.upper():4}  {self.name:18}"
        if self.status == "fail" and self.at_s is not None:
            return f"{head} first at t={self.at_s:.3f} s, {self.where}: {self.detail}"
        return f"{head} {self.detail}"


@dataclass
class _Ctx:
    log: RunLog
    robot: object  # harness.robots.Robot
    scenario: object  # harness.scenario.Scenario
    rules: Rules
    t0_ns: int

    def t(self, stamp_ns: int) -> float:
        return (int(stamp_ns) - self.t0_ns) / 1e9


def scenario_of(log: RunLog):
    """The effective scenario a log records (metadata ``scenario.effective``)."""
    from harness.scenario import Scenario

    text = log.metadata.get("scenario", {}).get("effective")
    if not text:
        raise ValueError(f"{log.path}: no effective scenario in the metadata (not written by hil run?)")
    return Scenario.model_validate(json.loads(text))


def plant_final_status(log: RunLog) -> dict | None:
    """The plant's final status summary (JSON detail of its finished/aborted status), if logged."""
    for _t, _s, st in reversed(log.statuses):
        if st.node == "plant" and st.state in (wire.FINISHED, wire.ABORTED):
            try:
                return json.loads(st.detail)
            except ValueError:
                return None
    return None


# ------------------------------------------------------------------ the rules


def _commands_finite(c: _Ctx) -> LogCheck:
    cmd = c.log.commands
    if len(cmd) == 0:
        return LogCheck("commands_finite", "fail", "no commands in the log")
    bad = ~np.all(np.isfinite(cmd.effort), axis=1)
    if not bad.any():
        return LogCheck("commands_finite", "pass", f"{len(cmd)} commands, all finite")
    i = int(np.flatnonzero(bad)[0])
    return LogCheck("commands_finite", "fail", f"{int(bad.sum())} command(s) with non-finite effort {cmd.effort[i].tolist()}",
                    c.t(cmd.stamp_ns[i]), f"command seq {cmd.seq[i]} (answers state {cmd.state_seq[i]})")


def _torque_limits(c: _Ctx) -> LogCheck:
    cmd = c.log.commands
    if len(cmd) == 0:
        return LogCheck("torque_limits", "skip", "no commands in the log")
    lim = np.asarray(c.robot.tau_max) + c.rules.torque_margin_nm
    over = np.abs(np.nan_to_num(cmd.effort, nan=np.inf)) > lim
    rows = np.flatnonzero(over.any(axis=1))
    if not len(rows):
        peak = float(np.max(np.abs(cmd.effort) / lim))
        return LogCheck("torque_limits", "pass", f"all within tau_max {lim.tolist()} Nm (peak {peak:.0%} of the limit)")
    i = int(rows[0])
    j = int(np.flatnonzero(over[i])[0])
    return LogCheck("torque_limits", "fail",
                    f"joint {j + 1} commanded {cmd.effort[i, j]:.3f} Nm, limit {lim[j]:g} Nm ({len(rows)} command(s) over)",
                    c.t(cmd.stamp_ns[i]), f"command seq {cmd.seq[i]}")


def _answered_state_stamps(c: _Ctx) -> np.ndarray:
    stamp_of = {s % _U32: t for s, t in zip(c.log.states.seq.tolist(), c.log.states.stamp_ns.tolist())}
    return np.array([stamp_of.get(s % _U32, -1) for s in c.log.commands.state_seq.tolist()], dtype=np.int64)


def _torque_rate(c: _Ctx) -> LogCheck:
    limit = c.rules.tau_rate_max_nm_s or c.robot.tau_rate_max
    if limit is None:
        return LogCheck("torque_rate", "skip", f"robot {c.robot.name} has no torque-rate limit and the rules set none")
    cmd = c.log.commands
    order = np.argsort(cmd.seq, kind="stable")
    stamps = _answered_state_stamps(c)[order]
    tau = cmd.effort[order]
    if len(order) < 2:
        return LogCheck("torque_rate", "skip", "fewer than two commands")
    dt = np.diff(stamps) / 1e9
    ok = (stamps[1:] >= 0) & (stamps[:-1] >= 0) & (dt > 0)
    rate = np.zeros_like(tau[1:])
    rate[ok] = np.abs(np.diff(tau, axis=0)[ok]) / dt[ok, None]
    bad = np.flatnonzero((rate > limit).any(axis=1))
    if not len(bad):
        return LogCheck("torque_rate", "pass", f"max {float(rate.max()):.1f} Nm/s <= {limit:g} Nm/s over {int(ok.sum())} steps")
    i = int(bad[0]) + 1
    j = int(np.argmax(rate[i - 1]))
    return LogCheck("torque_rate", "fail", f"joint {j + 1} at {rate[i - 1, j]:.1f} Nm/s > {limit:g} Nm/s ({len(bad)} step(s) over)",
                    c.t(cmd.stamp_ns[order[i]]), f"command seq {cmd.seq[order[i]]}")


def _joint_limits(c: _Ctx) -> LogCheck:
    st = c.log.states
    if len(st) == 0:
        return LogCheck("joint_limits", "fail", "no states in the log")
    m = c.rules.joint_limit_margin_rad
    lo, hi = np.asarray(c.robot.q_min) - m, np.asarray(c.robot.q_max) + m
    out = (st.q < lo) | (st.q > hi)
    rows = np.flatnonzero(out.any(axis=1))
    if not len(rows):
        return LogCheck("joint_limits", "pass", f"{len(st)} states within the joint ranges")
    i = int(rows[0])
    j = int(np.flatnonzero(out[i])[0])
    return LogCheck("joint_limits", "fail", f"joint {j + 1} at {st.q[i, j]:.4f} rad, range [{lo[j]:.4f}, {hi[j]:.4f}]",
                    c.t(st.stamp_ns[i]), f"state seq {st.seq[i]}")


def _first_gap(seqs: np.ndarray) -> int | None:
    """The first missing seq in 0..max of ``seqs`` (unique, sorted), or None."""
    if not len(seqs):
        return None
    if seqs[0] != 0:
        return 0
    d = np.flatnonzero(np.diff(seqs) > 1)
    return int(seqs[d[0]] + 1) if len(d) else None


def _sequence(c: _Ctx) -> LogCheck:
    log = c.log
    final = plant_final_status(log)
    if final is None:
        return LogCheck("sequence", "fail", "no final plant status in the log, so the injected drops are unknown")
    injected = int(final.get("states_dropped", 0))
    problems: list[tuple[float, str, str]] = []
    st_seqs = np.unique(log.states.seq)
    missing = int(st_seqs[-1] + 1 - len(st_seqs)) if len(st_seqs) else 0
    if missing > injected:
        g = _first_gap(st_seqs)
        prev = log.states.stamp_ns[log.states.seq < g] if g else log.states.stamp_ns[:1]
        problems.append((c.t(prev.max()) if len(prev) else 0.0, f"state seq {g} missing",
                         f"{missing} state(s) missing, the plant dropped {injected} on purpose"))
    for name, series in (("command", log.commands), ("reference", log.references)):
        seqs = np.unique(series.seq)
        g = _first_gap(seqs)
        if g is not None:
            before = series.stamp_ns[series.seq < g]
            problems.append((c.t(before.max()) if len(before) else 0.0, f"{name} seq {g} missing",
                             f"{int(seqs[-1] + 1 - len(seqs)) if len(seqs) else 0} {name}(s) missing from the log"))
    answered = set((log.commands.state_seq % _U32).tolist())
    unanswered = [i for i, s in enumerate(log.states.seq.tolist()) if s % _U32 not in answered]
    tail_ok = c.scenario.clock == "realtime"  # the run may end before the newest states are answered
    if unanswered and tail_ok:
        n = len(log.states)
        unanswered = [i for i in unanswered if i < n - 5]
    if unanswered:
        i = unanswered[0]
        problems.append((c.t(log.states.stamp_ns[i]), f"state seq {log.states.seq[i]}",
                         f"{len(unanswered)} state(s) never answered by a command"))
    if not problems:
        return LogCheck("sequence", "pass", f"{missing} state gap(s) = {injected} injected; commands and references complete")
    at, where, what = min(problems)
    return LogCheck("sequence", "fail", "; ".join(p[2] for p in problems), at, where)


def _latency(c: _Ctx) -> LogCheck:
    from harness.metrics import applied_commands

    deadline = c.rules.latency_deadline_ms or c.scenario.watchdog_ms
    ap = applied_commands(c.log)
    if not len(ap.command_seq):
        return LogCheck("latency", "fail", "no applied-command reports in the log")
    lat = ap.latency_ns / 1e6
    bad = np.flatnonzero(lat > deadline)
    if not len(bad):
        return LogCheck("latency", "pass", f"max {float(lat.max()):.3f} ms <= deadline {deadline:g} ms ({len(lat)} commands)")
    i = int(bad[0])
    return LogCheck("latency", "fail", f"{lat[i]:.3f} ms > deadline {deadline:g} ms ({len(bad)} command(s) late)",
                    c.t(ap.at_ns[i]), f"command seq {ap.command_seq[i]} (answers state {ap.state_seq[i]})")


def moving_average(t: np.ndarray, d: np.ndarray, window_s: float) -> np.ndarray:
    """Centred moving average of ``d`` (N, n) over ``window_s`` of ``t``, one-sided at the ends."""
    c = np.vstack([np.zeros((1, d.shape[1])), np.cumsum(d, axis=0)])
    lo = np.searchsorted(t, t - window_s / 2, side="left")
    hi = np.searchsorted(t, t + window_s / 2, side="right")
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def settle_time(t: np.ndarray, d: np.ndarray, tol_rel: float, tol_abs: float,
                window_s: float | None = None) -> tuple[float | None, np.ndarray]:
    """Seconds from ``t[0]`` after which ``d`` (N, n) stays within a band around its target; None if never.

    Target: the final value (mean over the last 10 %) when ``window_s`` is None, for a disturbance that
    is constant once it acts; else the centred moving average over ``window_s``, for one that varies
    along the path (an actuator fault scales the torque, an end-effector force maps through J(q)^T):
    the estimate has settled when its onset transient is gone and it moves only as smoothly as that.
    Band: ``max(tol_rel * |target|, tol_abs)``. Returns (settle time, final target).
    """
    n_tail = max(1, len(t) // 10)
    if window_s is None:
        target = np.broadcast_to(d[-n_tail:].mean(axis=0), d.shape)
    else:
        target = moving_average(t, d, window_s)
        n_tail = max(1, len(t) - int(np.searchsorted(t, t[-1] - window_s / 2, side="right")))  # one-sided averages
    band = np.maximum(tol_rel * np.abs(target), tol_abs)
    outside = np.flatnonzero((np.abs(d - target) > band).any(axis=1))
    final = np.asarray(target[-1])
    if not len(outside):
        return 0.0, final
    last = int(outside[-1])
    if last >= len(t) - n_tail:
        return None, final
    return float(t[last + 1] - t[0]), final


# disturbance kinds (the onset event's detail) whose lumped effect is constant once it acts
CONSTANT_DISTURBANCES = ("joint_torque",)


def _observer_settling(c: _Ctx) -> LogCheck:
    est = c.log.estimates
    if len(est) == 0 or est.disturbance.size == 0:
        return LogCheck("observer_settling", "skip", "no disturbance estimates in the log (controller without an observer)")
    onsets = sorted((e.stamp_ns, e.detail) for _t, _s, e in c.log.events if e.kind == "disturbance_onset")
    if not onsets:
        return LogCheck("observer_settling", "skip", "no disturbance onset in the log")
    order = np.argsort(est.stamp_ns, kind="stable")
    ts, d = est.stamp_ns[order], est.disturbance[order]
    T = c.rules.settle_time_s
    worst = 0.0
    for k, (onset, kind) in enumerate(onsets):
        end = onsets[k + 1][0] if k + 1 < len(onsets) else np.iinfo(np.int64).max
        sel = (ts >= onset) & (ts < end)
        if sel.sum() < 10:
            return LogCheck("observer_settling", "fail", f"only {int(sel.sum())} estimates after the onset",
                            c.t(onset), f"disturbance onset {k + 1} ({kind})")
        window = None if kind in CONSTANT_DISTURBANCES else c.rules.settle_window_s
        s, final = settle_time(ts[sel] / 1e9, d[sel], c.rules.settle_tol_rel, c.rules.settle_tol_abs, window)
        if s is None or s > T:
            what = "never settles" if s is None else f"settles after {s:.3f} s"
            how = "to its final value" if window is None else f"onto its {window:g} s moving average"
            return LogCheck("observer_settling", "fail", f"{what} {how} > {T:g} s (last estimate {np.round(final, 3).tolist()})",
                            c.t(onset + int(T * 1e9)), f"estimate after disturbance onset {k + 1} ({kind})")
        worst = max(worst, s)
    return LogCheck("observer_settling", "pass", f"{len(onsets)} onset(s), slowest settles in {worst:.3f} s <= {T:g} s")


def _ee_rmse(c: _Ctx) -> LogCheck:
    from harness.metrics import ee_errors

    bound = c.rules.ee_rmse_max_m or c.scenario.checks.ee_rmse_max_m
    if bound is None:
        return LogCheck("ee_rmse", "skip", "no bound (rules ee_rmse_max_m or the scenario's checks.ee_rmse_max_m)")
    si, _ri, _a, err = ee_errors(c.log, c.robot)
    if not err.size:
        return LogCheck("ee_rmse", "fail", "no states paired with references")
    rmse = float(np.sqrt(np.mean(err**2)))
    if rmse <= bound:
        return LogCheck("ee_rmse", "pass", f"{rmse:.6g} m <= {bound:g} m")
    # where it first failed: the first state from which the running RMSE exceeds the bound for good
    running = np.sqrt(np.cumsum(err**2) / np.arange(1, len(err) + 1))
    ok_idx = np.flatnonzero(running <= bound)
    i = int(ok_idx[-1] + 1) if len(ok_idx) else 0
    i = min(i, len(err) - 1)
    st = c.log.states
    return LogCheck("ee_rmse", "fail", f"{rmse:.6g} m > {bound:g} m (running RMSE over the bound from here on)",
                    c.t(st.stamp_ns[si[i]]), f"state seq {st.seq[si[i]]}")


RULES: dict[str, Callable[[_Ctx], LogCheck]] = {
    "commands_finite": _commands_finite,
    "torque_limits": _torque_limits,
    "torque_rate": _torque_rate,
    "joint_limits": _joint_limits,
    "sequence": _sequence,
    "latency": _latency,
    "observer_settling": _observer_settling,
    "ee_rmse": _ee_rmse,
}


def check_log(log: RunLog, rules: Rules | None = None, *, scenario=None, robot=None) -> list[LogCheck]:
    """Run every rule on ``log``; scenario and robot default to the ones the log records."""
    from harness.robots import load_robot

    rules = rules or Rules()
    scenario = scenario or scenario_of(log)
    robot = robot or load_robot(scenario.robot)
    t0 = int(log.states.stamp_ns.min()) if len(log.states) else 0
    ctx = _Ctx(log, robot, scenario, rules, t0)
    out = []
    for name, fn in RULES.items():
        if name in rules.skip:
            out.append(LogCheck(name, "skip", "skipped by the rules"))
            continue
        try:
            out.append(fn(ctx))
        except Exception as exc:  # a rule that cannot evaluate this log must say so, not hide the others
            out.append(LogCheck(name, "fail", f"could not evaluate: {type(exc).__name__}: {exc}"))
    return out


def check_log_file(path: str | Path, rules: Rules | None = None) -> list[LogCheck]:
    return check_log(read_log(path), rules)


def assert_log_ok(log: RunLog | str | Path, rules: Rules | None = None, only: tuple[str, ...] | None = None) -> list[LogCheck]:
    """pytest helper: raise AssertionError listing every failed rule (of ``only``, if given)."""
    log = log if isinstance(log, RunLog) else read_log(log)
    results = check_log(log, rules)
    failed = [r for r in results if r.status == "fail" and (only is None or r.name in only)]
    if failed:
        raise AssertionError(f"{log.path}: log checks failed:\n" + "\n".join(r.line() for r in failed))
    return results


def format_checks(results: list[LogCheck]) -> str:
    return "\n".join(r.line() for r in results)


def as_check_results(results: list[LogCheck]):
    """The failed and passed (not skipped) rules as ``harness.metrics.CheckResult`` rows, for a RunResult."""
    from harness.metrics import CheckResult

    out = []
    for r in results:
        if r.status == "skip":
            continue
        msg = f"log {r.name}: {r.detail}" if r.status == "pass" else f"log {r.line().split(None, 1)[1].strip()}"
        out.append(CheckResult(f"log.{r.name}", r.passed, 0 if r.passed else 1, 0, msg))
    return out
