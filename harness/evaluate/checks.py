"""Properties of a run checked from its log alone (``hil check``, ``hil run``, ``hil suite``, pytest).

Every rule gives one ``Check``: a verdict (pass, fail or skip, with the reason), the number it judged
(``value``) against its ``limit`` in ``unit``, and for a failure the run time and the place it first
failed. The scenario's own limits (its ``checks:`` section) are checks here too, so a run is judged by
one list: those a criterion says the same as (``Checks.as_criteria``) are that criterion judged by the
criteria's code (harness.evaluate.criteria.Judge) and reported under the check's name, as they always were.

Rules and their limits:

- ``command_shape``: every command is one finite value per joint of the robot, as the plant requires of a
  command it applies (value: the commands that are not);
- ``commands_finite``: every command effort of the robot's length is a finite number (value: non-finite commands);
- ``torque_limits``: every command of the robot's length within its ``tau_max`` (+ ``torque_margin_nm``)
  (value: the peak |tau| / limit over all joints and commands);
- ``torque_rate``: |d tau / dt| between consecutive commands within ``robot.tau_rate_max``
  (or ``tau_rate_max_nm_s``; skipped when neither is known, e.g. the serial arms);
  dt is the stamp difference of the states the two commands answer (value: the peak rate, Nm/s);
- ``joint_limits``: every state position within ``[q_min, q_max]`` (+ ``joint_limit_margin_rad``)
  (value: the largest excursion past that range, rad; negative = the smallest clearance);
- ``sequence``: state seq gaps equal at most the plant's injected state drops (its final status),
  commands and references have no gaps, every state was answered (the last ones may be in flight
  when a realtime run ends), no command names a state the plant never sent (value: the count of what
  is missing or misnamed);
- ``answered_once``: no state was answered by more than one command (value: the states answered twice or more);
- ``latency``: each applied command's state->torque latency within ``latency_deadline_ms``
  (default: the scenario's watchdog, ``Scenario.watchdog_limit_ms``, the deadline the realtime watchdog enforces) (value: max, ms);
- ``observer_settling``: after each disturbance onset the estimate's disturbance stays within
  ``settle_tol_rel`` (floor ``settle_tol_abs``) of its target from ``settle_time_s`` on: the final
  value for a constant disturbance (joint_torque), else its ``settle_window_s`` moving average
  (``settle_time``); skipped when the log has no estimates (a controller without an observer)
  (value: the slowest settling time, s);
- ``complete``: the run happened to its end: the plant's own final status is present and ``finished``, it
  sent every state of the scenario but those it dropped on purpose, and the log is not sealed as
  ``interrupted`` (value: the states missing; a run that ended early is never a pass);
- ``refused``: nothing was refused on the run's namespace: no sample without the run key's MAC reached the
  recorder (its metadata), the plant refused no command (its final status; the first refusal's reason
  from its event) (value: the count);
- ``ee_rmse``: the criterion ee_error rms <= ``ee_rmse_max_m`` (the rules', else the scenario's checks),
  failing where the running RMSE goes over it for good;
- ``ee_max_err``: the criterion ee_error max <= the scenario's ``ee_max_err_max_m``;
- ``joint_rmse``, ``latency_p99``, ``drops``: the metric (harness.evaluate.metrics) within the scenario's
  limit of that name (no criterion's series gives these bit for bit: ``METRIC_LIMITS``);
  each skipped when the scenario sets no limit;
- ``error_events``: the criterion error_events count <= 0 (no event of severity error), unless the
  scenario allows them.

No rule raises on a log of malformed content (commands of any length, empty channels, NaN anywhere): it
judges what it can and says fail or skip with the reason (``tests/test_rules_malformed.py``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import yaml
from pydantic import Field, ValidationError

from harness.contract import vocabulary as vocab
from harness.contract.criteria import FAILURE
from harness.contract.errors import ConfigError
from harness.contract.scenario import Scenario
from harness.contract.strict import Strict
from harness.contract.vocabulary import Clock, FinalStatus
from harness.evaluate.criteria import Judge, Judged, judge_criteria
from harness.evaluate.metrics import Metrics, applied_commands, compute_metrics, of_length, usable
from harness.evaluate.verdict import FAIL, PASS, SKIP, Check
from harness.log.reader import RunLog, read_log
from harness.model.faults import steady_push
from harness.model.robots import Robot, load_robot

_U32 = 1 << 32


class Rules(Strict):
    """Limits for the log checks; a YAML file of these fields is ``hil check --rules``."""

    torque_margin_nm: float = Field(0.0, ge=0)
    tau_rate_max_nm_s: float | None = Field(None, gt=0, description="overrides/supplies the robot's torque-rate limit")
    joint_limit_margin_rad: float = Field(0.0, ge=0)
    latency_deadline_ms: float | None = Field(None, gt=0, description="default: the scenario's watchdog (watchdog_limit_ms)")
    settle_time_s: float = Field(1.0, gt=0)
    settle_tol_rel: float = Field(0.1, gt=0)
    settle_tol_abs: float = Field(0.5, ge=0, description="Nm; floor of the settling band")
    settle_window_s: float = Field(0.5, gt=0, description="moving-average window for disturbances that vary (harness.evaluate.checks.settle_time)")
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
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    except (yaml.YAMLError, ValidationError) as exc:
        raise ConfigError(f"{path}: not valid rules: {exc}") from None


@dataclass
class _Ctx:
    log: RunLog
    robot: Robot
    scenario: Scenario
    rules: Rules
    metrics: Metrics
    t0_ns: int

    def t(self, stamp_ns: int) -> float:
        return (int(stamp_ns) - self.t0_ns) / 1e9


def scenario_of(log: RunLog) -> Scenario:
    """The effective scenario a log records (metadata ``scenario.effective``); its controller stays unresolved."""
    text = log.metadata.get("scenario", {}).get("effective")
    if not text:
        raise ValueError(f"{log.path}: no effective scenario in the metadata (not written by hil run?)")
    return Scenario.model_validate(json.loads(text), context={"resolve_controller": False})


def plant_final_status(log: RunLog) -> FinalStatus | None:
    """The plant's final status record (detail of its finished/aborted status), if logged."""
    for _t, _s, st in reversed(log.statuses):
        if st.node == vocab.PLANT and st.state in vocab.ENDED:
            return FinalStatus.from_json(st.detail)
    return None


# ------------------------------------------------------------------ the rules


def _of_robot_length(c: _Ctx) -> np.ndarray:
    """Which commands carry one value per joint; only those have torques to judge."""
    return of_length(c.log, c.robot.nq)


def _usable(c: _Ctx) -> np.ndarray:
    return usable(c.log, c.robot.nq)


def _where_command(c: _Ctx, i: int) -> str:
    cmd = c.log.commands
    return f"command seq {cmd.seq[i]} (answers state {cmd.state_seq[i]})"


def _command_shape(c: _Ctx) -> Check:
    cmd = c.log.commands
    nq = c.robot.nq
    if len(cmd) == 0:
        return Check("command_shape", SKIP, "no commands in the log")
    right = _of_robot_length(c)
    bad = ~_usable(c)
    n = int(bad.sum())
    if not n:
        return Check("command_shape", PASS, f"{len(cmd)} commands, each {nq} finite values (one per joint)", 0, 0)
    parts = []
    if not right.all():
        lengths = sorted(set(cmd.lengths[~right].tolist())) if len(cmd.lengths) == len(cmd) else []
        parts.append(f"{int((~right).sum())} with {' or '.join(map(str, lengths)) or 'another number of'} values, "
                     f"robot {c.robot.name} has {nq} joints")
    if (right & bad).any():
        parts.append(f"{int((right & bad).sum())} with non-finite values")
    i = int(np.flatnonzero(bad)[0])
    return Check("command_shape", FAIL, f"{n} of {len(cmd)} command(s) not one finite value per joint: "
                 + "; ".join(parts), n, 0, "", c.t(cmd.stamp_ns[i]), _where_command(c, i))


def _commands_finite(c: _Ctx) -> Check:
    cmd = c.log.commands
    if len(cmd) == 0:
        return Check("commands_finite", FAIL, "no commands in the log", 0, 0)
    right = _of_robot_length(c)
    if not right.any():
        return Check("commands_finite", SKIP, f"no command has the robot's {c.robot.nq} values (rule command_shape)")
    bad = right & ~_usable(c)
    n = int(bad.sum())
    if not n:
        return Check("commands_finite", PASS, f"{int(right.sum())} commands, all finite", 0, 0)
    i = int(np.flatnonzero(bad)[0])
    return Check("commands_finite", FAIL, f"{n} command(s) with non-finite effort {cmd.effort[i].tolist()}", n, 0, "",
                 c.t(cmd.stamp_ns[i]), _where_command(c, i))


def _torque_limits(c: _Ctx) -> Check:
    cmd = c.log.commands
    if len(cmd) == 0:
        return Check("torque_limits", SKIP, "no commands in the log")
    judged = np.flatnonzero(_of_robot_length(c))
    if not len(judged):
        return Check("torque_limits", SKIP, f"no command has the robot's {c.robot.nq} values (rule command_shape)")
    lim = np.asarray(c.robot.tau_max) + c.rules.torque_margin_nm
    ratio = np.abs(np.nan_to_num(cmd.effort[judged], nan=np.inf)) / lim
    peak = float(ratio.max())
    over = ratio > 1.0
    rows = np.flatnonzero(over.any(axis=1))
    if not len(rows):
        return Check("torque_limits", PASS, f"all within tau_max {lim.tolist()} Nm (peak {peak:.0%} of the limit)",
                     peak, 1.0, "of tau_max")
    j = int(np.flatnonzero(over[rows[0]])[0])
    i = int(judged[rows[0]])
    return Check("torque_limits", FAIL,
                 f"joint {j + 1} commanded {cmd.effort[i, j]:.3f} Nm, limit {lim[j]:g} Nm ({len(rows)} command(s) over)",
                 peak, 1.0, "of tau_max", c.t(cmd.stamp_ns[i]), f"command seq {cmd.seq[i]}")


def _answered_state_stamps(c: _Ctx) -> np.ndarray:
    stamp_of = {s % _U32: t for s, t in zip(c.log.states.seq.tolist(), c.log.states.stamp_ns.tolist())}
    return np.array([stamp_of.get(s % _U32, -1) for s in c.log.commands.state_seq.tolist()], dtype=np.int64)


def _torque_rate(c: _Ctx) -> Check:
    limit = c.rules.tau_rate_max_nm_s or c.robot.tau_rate_max
    if limit is None:
        return Check("torque_rate", SKIP, f"robot {c.robot.name} has no torque-rate limit and the rules set none")
    cmd = c.log.commands
    usable = np.flatnonzero(_usable(c))  # a refused command never acted: no rate to or from it
    order = usable[np.argsort(cmd.seq[usable], kind="stable")]
    stamps = _answered_state_stamps(c)[order]
    tau = cmd.effort[order]
    if len(order) < 2:
        return Check("torque_rate", SKIP, "fewer than two usable commands")
    dt = np.diff(stamps) / 1e9
    ok = (stamps[1:] >= 0) & (stamps[:-1] >= 0) & (dt > 0)
    rate = np.zeros_like(tau[1:])
    rate[ok] = np.abs(np.diff(tau, axis=0)[ok]) / dt[ok, None]
    peak = float(rate.max())
    bad = np.flatnonzero((rate > limit).any(axis=1))
    if not len(bad):
        return Check("torque_rate", PASS, f"max {peak:.1f} Nm/s <= {limit:g} Nm/s over {int(ok.sum())} steps",
                     peak, limit, "Nm/s")
    i = int(bad[0]) + 1
    j = int(np.argmax(rate[i - 1]))
    return Check("torque_rate", FAIL, f"joint {j + 1} at {rate[i - 1, j]:.1f} Nm/s > {limit:g} Nm/s ({len(bad)} step(s) over)",
                 peak, limit, "Nm/s", c.t(cmd.stamp_ns[order[i]]), f"command seq {cmd.seq[order[i]]}")


def _joint_limits(c: _Ctx) -> Check:
    st = c.log.states
    if len(st) == 0:
        return Check("joint_limits", FAIL, "no states in the log")
    if (why := _states_problem(c)) is not None:
        return Check("joint_limits", FAIL, why)
    m = c.rules.joint_limit_margin_rad
    lo, hi = np.asarray(c.robot.q_min) - m, np.asarray(c.robot.q_max) + m
    excursion = float(np.max(np.maximum(st.q - hi, lo - st.q)))
    out = (st.q < lo) | (st.q > hi) | ~np.isfinite(st.q)  # a position that is no number is in no range
    rows = np.flatnonzero(out.any(axis=1))
    if not len(rows):
        return Check("joint_limits", PASS, f"{len(st)} states within the joint ranges", excursion, 0.0, "rad")
    i = int(rows[0])
    j = int(np.flatnonzero(out[i])[0])
    return Check("joint_limits", FAIL, f"joint {j + 1} at {st.q[i, j]:.4f} rad, range [{lo[j]:.4f}, {hi[j]:.4f}]",
                 excursion, 0.0, "rad", c.t(st.stamp_ns[i]), f"state seq {st.seq[i]}")


def _states_problem(c: _Ctx) -> str | None:
    """Why the states cannot be read as the robot's positions, or None."""
    q = c.log.states.q
    if q.ndim != 2 or q.shape[1] != c.robot.nq:
        return f"the states carry {q.shape[1] if q.ndim == 2 else 0} positions, robot {c.robot.name} has {c.robot.nq} joints"
    return None


def _first_gap(seqs: np.ndarray) -> int | None:
    """The first missing seq in 0..max of ``seqs`` (unique, sorted), or None."""
    if not len(seqs):
        return None
    if seqs[0] != 0:
        return 0
    d = np.flatnonzero(np.diff(seqs) > 1)
    return int(seqs[d[0]] + 1) if len(d) else None


def _sequence(c: _Ctx) -> Check:
    log = c.log
    final = plant_final_status(log)
    if final is None:
        return Check("sequence", FAIL, "no final plant status in the log, so the injected drops are unknown")
    injected = final.states_dropped
    problems: list[tuple[float, str, str]] = []
    missing_total = 0
    st_seqs = np.unique(log.states.seq)
    missing = int(st_seqs[-1] + 1 - len(st_seqs)) if len(st_seqs) else 0
    if missing > injected:
        missing_total += missing - injected
        g = _first_gap(st_seqs)
        prev = log.states.stamp_ns[log.states.seq < g] if g else log.states.stamp_ns[:1]
        problems.append((c.t(prev.max()) if len(prev) else 0.0, f"state seq {g} missing",
                         f"{missing} state(s) missing, the plant dropped {injected} on purpose"))
    for name, series in (("command", log.commands), ("reference", log.references)):
        seqs = np.unique(series.seq)
        g = _first_gap(seqs)
        if g is not None:
            n = int(seqs[-1] + 1 - len(seqs)) if len(seqs) else 0
            missing_total += n
            before = series.stamp_ns[series.seq < g]
            problems.append((c.t(before.max()) if len(before) else 0.0, f"{name} seq {g} missing",
                             f"{n} {name}(s) missing from the log"))
    sent = set((log.states.seq % _U32).tolist())
    misnamed = [i for i, s in enumerate(log.commands.state_seq.tolist()) if s % _U32 not in sent]
    if misnamed:  # a state the plant dropped on purpose was never sent either, so no answer can name it
        missing_total += len(misnamed)
        i = misnamed[0]
        problems.append((c.t(log.commands.stamp_ns[i]), _where_command(c, i),
                         f"{len(misnamed)} command(s) answer a state the plant never sent"))
    answered = set((log.commands.state_seq % _U32).tolist())
    # once the plant stopped the arm (watchdog, failed criterion) it takes no command: its states then need none
    stops = [e.stamp_ns for _t, _s, e in log.events if e.kind in STOP_EVENTS]
    stop_ns = min(stops) if stops else None
    unanswered = [i for i, s in enumerate(log.states.seq.tolist()) if s % _U32 not in answered
                  and (stop_ns is None or log.states.stamp_ns[i] <= stop_ns)]
    tail_ok = c.scenario.clock == Clock.REALTIME  # the run may end before the newest states are answered
    if unanswered and tail_ok:
        n = len(log.states)
        unanswered = [i for i in unanswered if i < n - 5]
    if unanswered:
        missing_total += len(unanswered)
        i = unanswered[0]
        problems.append((c.t(log.states.stamp_ns[i]), f"state seq {log.states.seq[i]}",
                         f"{len(unanswered)} state(s) never answered by a command"))
    if not problems:
        return Check("sequence", PASS, f"{missing} state gap(s) = {injected} injected; commands and references complete",
                     0, 0)
    at, where, what = min(problems)
    return Check("sequence", FAIL, "; ".join(p[2] for p in problems), missing_total, 0, "", at, where)


def _answered_once(c: _Ctx) -> Check:
    cmd = c.log.commands
    if len(cmd) == 0:
        return Check("answered_once", SKIP, "no commands in the log")
    _states, counts = np.unique(cmd.state_seq % _U32, return_counts=True)
    twice = np.flatnonzero(counts > 1)
    if not len(twice):
        return Check("answered_once", PASS, f"{len(counts)} states, each answered by one command", 0, 0)
    k = int(_states[twice[0]])
    i = int(np.flatnonzero(cmd.state_seq % _U32 == k)[1])
    return Check("answered_once", FAIL, f"{len(twice)} state(s) answered more than once (state {k}: "
                 f"{int(counts[twice[0]])} commands)", int(len(twice)), 0, "", c.t(cmd.stamp_ns[i]),
                 f"command seq {cmd.seq[i]} (answers state {k})")


def _latency(c: _Ctx) -> Check:
    deadline = c.rules.latency_deadline_ms or c.scenario.watchdog_limit_ms
    ap = applied_commands(c.log)
    if not len(ap.command_seq):
        return Check("latency", FAIL, "no applied-command reports in the log", None, deadline, "ms")
    # answers to states the plant sent while its own loop was behind (plant_sim's StallWatch) are late through
    # no fault of the controller: the plant's stall, not the controller's latency
    final = plant_final_status(c.log)
    windows = (final.extra.get("plant_stall_windows_ns") if final else None) or []
    stamp = ap.at_ns - ap.latency_ns
    judged = np.ones(len(stamp), bool)
    for lo, hi in windows:
        judged &= ~((stamp >= lo) & (stamp <= hi))
    excused = f"; {int((~judged).sum())} answer(s) to states of the plant's own stalls excused" if windows else ""
    lat = np.where(judged, ap.latency_ns, 0) / 1e6
    worst = float(lat.max())
    bad = np.flatnonzero(lat > deadline)
    if not len(bad):
        return Check("latency", PASS, f"max {worst:.3f} ms <= deadline {deadline:g} ms ({int(judged.sum())} commands"
                     f"{excused})", worst, deadline, "ms")
    i = int(bad[0])
    return Check("latency", FAIL, f"{lat[i]:.3f} ms > deadline {deadline:g} ms ({len(bad)} command(s) late)",
                 worst, deadline, "ms", c.t(ap.at_ns[i]), f"command seq {ap.command_seq[i]} (answers state {ap.state_seq[i]})")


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
    the estimate has settled when its onset transient is gone and it moves only as smoothly as that. The
    run's last ``window_s`` is not judged then: a move in its second half has no centred average around it
    (a one-sided one lags whatever the estimate does there: a ramp by a quarter window of it), and the
    averages of the first half reach into it.
    Band: ``max(tol_rel * |target|, tol_abs)``. Returns (settle time, final target).
    """
    if window_s is None:
        n_tail = max(1, len(t) // 10)  # still moving in the last tenth: never settled
        target = np.broadcast_to(d[-n_tail:].mean(axis=0), d.shape)
        judged = len(t)
    else:
        target = moving_average(t, d, window_s)
        judged, n_tail = int(np.searchsorted(t, t[-1] - window_s, side="right")), 1
    final = np.asarray(target[-1])
    if judged == 0:
        return None, final  # shorter than a window: nothing to judge against
    band = np.maximum(tol_rel * np.abs(target[:judged]), tol_abs)
    outside = np.flatnonzero((np.abs(d[:judged] - target[:judged]) > band).any(axis=1))
    if not len(outside):
        return 0.0, final
    last = int(outside[-1])
    if last >= judged - n_tail:
        return None, final
    return float(t[last + 1] - t[0]), final


def _observer_settling(c: _Ctx) -> Check:
    est = c.log.estimates
    if len(est) == 0 or est.disturbance.size == 0:
        return Check("observer_settling", SKIP, "no disturbance estimates in the log (controller without an observer)")
    onsets = sorted((e.stamp_ns, e.detail) for _t, _s, e in c.log.events if e.kind == vocab.DISTURBANCE_ONSET)
    if not onsets:
        return Check("observer_settling", SKIP, "no disturbance onset in the log")
    order = np.argsort(est.stamp_ns, kind="stable")
    ts, d = est.stamp_ns[order], est.disturbance[order]
    T = c.rules.settle_time_s
    worst = 0.0
    for k, (onset, kind) in enumerate(onsets):
        end = onsets[k + 1][0] if k + 1 < len(onsets) else np.iinfo(np.int64).max
        sel = (ts >= onset) & (ts < end)
        if sel.sum() < 10:
            return Check("observer_settling", FAIL, f"only {int(sel.sum())} estimates after the onset", None, T, "s",
                         c.t(onset), f"disturbance onset {k + 1} ({kind})")
        # the onset event's detail is the fault's kind: a constant push settles to a value, another onto an average
        window = None if steady_push(kind) else c.rules.settle_window_s
        s, final = settle_time(ts[sel] / 1e9, d[sel], c.rules.settle_tol_rel, c.rules.settle_tol_abs, window)
        if s is None or s > T:
            what = "never settles" if s is None else f"settles after {s:.3f} s"
            how = "to its final value" if window is None else f"onto its {window:g} s moving average"
            return Check("observer_settling", FAIL, f"{what} {how} > {T:g} s (last estimate {np.round(final, 3).tolist()})",
                         math.inf if s is None else s, T, "s", c.t(onset + int(T * 1e9)),
                         f"estimate after disturbance onset {k + 1} ({kind})")
        worst = max(worst, s)
    return Check("observer_settling", PASS, f"{len(onsets)} onset(s), slowest settles in {worst:.3f} s <= {T:g} s",
                 worst, T, "s")


def _complete(c: _Ctx) -> Check:
    n_steps = c.scenario.n_steps
    outcome = c.log.metadata.get("seal", {}).get("outcome", "")
    if outcome == vocab.INTERRUPTED:
        return Check("complete", FAIL, "the run was interrupted (sealed with outcome interrupted)")
    ended = [st for _t, _s, st in c.log.statuses if st.node == vocab.PLANT and st.state in vocab.ENDED]
    if not ended:
        return Check("complete", FAIL, "no final status from the plant: the run did not end as a run ends")
    final = FinalStatus.from_json(ended[-1].detail)
    injected = final.states_dropped if final else 0
    sent = len(np.unique(c.log.states.seq)) + injected
    missing = n_steps - sent
    if ended[-1].state != vocab.FINISHED:
        return Check("complete", FAIL, f"the plant {ended[-1].state}: {n_steps - missing} of {n_steps} states",
                     missing, 0, "states", c.t(ended[-1].stamp_ns), f"plant {ended[-1].state}")
    if missing:
        return Check("complete", FAIL, f"{n_steps - missing} of {n_steps} states ({injected} dropped on purpose)",
                     missing, 0, "states")
    return Check("complete", PASS, f"all {n_steps} states ({injected} dropped on purpose); the plant finished", 0, 0,
                 "states")


def _refused(c: _Ctx) -> Check:
    rec = c.log.metadata.get("recorder", {})
    if "samples_unauthenticated" not in rec:
        return Check("refused", SKIP, "the recorder did not verify messages (a log from before run keys)")
    forged = int(rec["samples_unauthenticated"])
    final = plant_final_status(c.log)
    rejected = final.commands_rejected + final.commands_unauthenticated if final else 0
    n = forged + rejected
    if not n:
        return Check("refused", PASS, "every message carried the run key's MAC; the plant refused no command", 0, 0)
    parts = []
    if forged:
        parts.append(f"{forged} sample(s) without the run key's MAC ({rec.get('unauthenticated_keys', '')})")
    if final and final.commands_unauthenticated:
        parts.append(f"the plant refused {final.commands_unauthenticated} unauthenticated command(s)")
    if final and final.commands_rejected:
        parts.append(f"the plant refused {final.commands_rejected} unusable command(s)")
    first = next((e for _t, _s, e in c.log.events if e.kind in REFUSAL_EVENTS), None)
    if first is not None and first.detail:
        parts.append(f"first: {first.detail}")
    return Check("refused", FAIL, "; ".join(parts), n, 0, "", c.t(first.stamp_ns) if first else None,
                 f"{first.source}/{first.kind}" if first else None)


STOP_EVENTS = (vocab.WATCHDOG, vocab.CRITERION_FAILED)  # the plant stopped the arm and listens no more
REFUSAL_EVENTS = (vocab.COMMAND_UNAUTHENTICATED, vocab.COMMAND_REJECTED, vocab.STATE_UNAUTHENTICATED,
                  vocab.STATE_REJECTED)


def _metric_limit(rule: str, field_name: str, key: str, unit: str, limit: float | None, value: float | None,
                  ok: bool) -> Check:
    """A ``checks:`` limit on a metric as reported: ``key = value unit <= limit unit``."""
    u = f" {unit}" if unit else ""
    if limit is None:
        return Check(rule, SKIP, f"the scenario sets no checks.{field_name}", None, None, unit)
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return Check(rule, FAIL, f"{key}: no data in the log (limit {limit:g}{u})", None, limit, unit)
    return Check(rule, PASS if ok else FAIL, f"{key} = {value:.6g}{u} {'<=' if ok else '>'} limit {limit:g}{u}",
                 value, limit, unit)


def _ee_rmse(c: _Ctx, j: Judged | None) -> Check:
    """``ee_rmse``: the criterion ee_error rms <= the limit (the rules' ``ee_rmse_max_m``, else the scenario's);
    a failure is placed where the running RMSE goes over the limit for good."""
    if j is None:
        return Check("ee_rmse", SKIP, "no bound (rules ee_rmse_max_m or the scenario's checks.ee_rmse_max_m)")
    bound = j.criterion.success_bound.hi
    if len(c.log.states) and (why := _states_problem(c)) is not None:
        return Check("ee_rmse", FAIL, why, None, bound, "m")
    err = j.inside.v
    if not err.size:
        return Check("ee_rmse", FAIL, "no states paired with references", None, bound, "m")
    rmse = j.value
    if not math.isfinite(rmse):
        return Check("ee_rmse", FAIL, "the end-effector error is not a number (a NaN position or reference)",
                     rmse, bound, "m")
    if j.grade != FAILURE:
        return Check("ee_rmse", PASS, f"{rmse:.6g} m <= {bound:g} m", rmse, bound, "m")
    running = np.sqrt(np.cumsum(err**2) / np.arange(1, len(err) + 1))
    ok_idx = np.flatnonzero(running <= bound)
    i = min(int(ok_idx[-1] + 1) if len(ok_idx) else 0, len(err) - 1)
    return Check("ee_rmse", FAIL, f"{rmse:.6g} m > {bound:g} m (running RMSE over the bound from here on)",
                 rmse, bound, "m", float(j.inside.t[i]), f"state seq {j.inside.of[i]}")


def _ee_max_err(c: _Ctx, j: Judged | None) -> Check:
    """``ee_max_err``: the criterion ee_error max <= ``checks.ee_max_err_max_m``."""
    limit = None if j is None else j.criterion.success_bound.hi
    return _metric_limit("ee_max_err", "ee_max_err_max_m", "ee_max_err_m", "m", limit,
                         None if j is None else j.value, j is not None and j.grade != FAILURE)


def _error_events(c: _Ctx, j: Judged | None) -> Check:
    """``error_events``: the criterion error_events count <= 0, unless the scenario allows them."""
    if j is None:
        return Check("error_events", SKIP, "the scenario allows error events")
    n = int(j.value)
    if j.grade != FAILURE:
        return Check("error_events", PASS, "no error events", 0, 0)
    first = c.log.events[int(j.inside.of.min())][-1]  # the first in the log's order
    why = f" ({first.detail})" if first.detail else ""
    return Check("error_events", FAIL, f"{n} error event(s); first {first.source}/{first.kind}{why}", n, 0, "", None,
                 f"{first.source}/{first.kind}")


# the scenario's ``checks:`` limits read as criteria (Checks.as_criteria), by check name, in the order reported
LIMIT_RULES: dict[str, Callable[[_Ctx, Judged | None], Check]] = {
    "ee_rmse": _ee_rmse,
    "ee_max_err": _ee_max_err,
}

# limits on a metric that no criterion's series gives bit for bit: rule -> (checks field, metric key, unit)
METRIC_LIMITS: dict[str, tuple[str, str, str]] = {
    "joint_rmse": ("joint_rmse_max_rad", "joint_rmse_rad", "rad"),  # RMS over every joint, not a per-state sample's
    "latency_p99": ("latency_p99_max_ms", "latency_p99_ms", "ms"),  # of milliseconds: a criterion's is of seconds
    "drops": ("drops_max", "drops", ""),  # states and commands missing: no series of samples
}


def scenario_limits(c: _Ctx, judge: Judge) -> list[Check]:
    """The scenario's ``checks:`` limits, each as the check it has always been reported as: those that read as
    a criterion judged by the criteria's code (``Judge``), the others on the computed metrics."""
    limits = c.scenario.checks
    if c.rules.ee_rmse_max_m is not None:  # the rules' limit replaces the scenario's
        limits = limits.model_copy(update={"ee_rmse_max_m": c.rules.ee_rmse_max_m})
    as_criteria = limits.as_criteria()

    def judged(name: str) -> Judged | None:
        crit = as_criteria.get(name)
        return None if crit is None else judge.judge(crit)

    out = [_guarded(name, lambda name=name, rule=rule: rule(c, judged(name))) for name, rule in LIMIT_RULES.items()]
    for rule, (field_name, key, unit) in METRIC_LIMITS.items():
        limit, value = getattr(limits, field_name), c.metrics.get(key, math.nan)
        out.append(_metric_limit(rule, field_name, key, unit, limit, value,
                                 limit is not None and value is not None and bool(value <= limit)))
    out.append(_guarded("error_events", lambda: _error_events(c, judged("error_events"))))
    return out


def _guarded(name: str, rule: Callable[[], Check]) -> Check:
    """A rule that cannot evaluate this log says so, not hide the others."""
    try:
        return rule()
    except Exception as exc:
        return Check(name, FAIL, f"could not evaluate: {type(exc).__name__}: {exc}")


RULES: dict[str, Callable[[_Ctx], Check]] = {
    "command_shape": _command_shape,
    "commands_finite": _commands_finite,
    "torque_limits": _torque_limits,
    "torque_rate": _torque_rate,
    "joint_limits": _joint_limits,
    "sequence": _sequence,
    "answered_once": _answered_once,
    "complete": _complete,
    "latency": _latency,
    "observer_settling": _observer_settling,
    "refused": _refused,
}


def check_log(log: RunLog, rules: Rules | None = None, *, scenario: Scenario | None = None, robot: Robot | None = None,
              metrics: Metrics | None = None) -> list[Check]:
    """Every rule on ``log``; scenario, robot and metrics default to the ones the log records or implies."""
    rules = rules or Rules()
    scenario = scenario or scenario_of(log)
    robot = robot or load_robot(scenario.robot)
    metrics = metrics if metrics is not None else compute_metrics(log, robot)
    t0 = int(log.states.stamp_ns.min()) if len(log.states) else 0
    ctx = _Ctx(log, robot, scenario, rules, metrics, t0)
    out = []
    for name, fn in RULES.items():
        skipped = name in rules.skip
        out.append(Check(name, SKIP, "skipped by the rules") if skipped else _guarded(name, lambda fn=fn: fn(ctx)))
    judge = Judge(log, scenario, robot, t0)  # one series per metric for the limits and the criteria
    for chk in scenario_limits(ctx, judge) + judge_criteria(log, scenario, robot, t0, judge):
        out.append(Check(chk.name, SKIP, "skipped by the rules") if chk.name in rules.skip else chk)
    return out


def assert_log_ok(log: RunLog | str | Path, rules: Rules | None = None, only: tuple[str, ...] | None = None) -> list[Check]:
    """pytest helper: raise AssertionError listing every failed rule (of ``only``, if given)."""
    log = log if isinstance(log, RunLog) else read_log(log)
    results = check_log(log, rules)
    failed = [r for r in results if r.verdict == FAIL and (only is None or r.name in only)]
    if failed:
        raise AssertionError(f"{log.path}: log checks failed:\n" + "\n".join(r.line() for r in failed))
    return results
