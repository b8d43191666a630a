"""The scenario's criteria judged on a log: one ``Check`` each, graded SUCCESS, ACCEPTABLE or FAILURE.

The series are the ones harness.contract.criterion_metrics defines, built from the log alone: a per-state
metric by its sample function (harness.model.metric_samples, the one the plant judges live) on the logged
states and the references answering them, the others from the plant's applied-command reports and the
events (``LOG_SERIES``). Times are run time, seconds from the first state, as every check reports them. A
window opens at the start, at the first ``disturbance_onset`` event, or at disturbance i's
(harness.contract.criteria.Onsets tells which event is whose). A criterion the plant terminated the run on
(a ``criterion_failed`` event naming it) is a FAILURE at that event's time, whatever the logged samples say:
the plant saw every sample, the log only those it sent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from harness.contract import vocabulary as vocab
from harness.contract import wire
from harness.contract.criteria import ACCEPTABLE, FAILURE, Criterion, Grade, Onsets, reduce_series, window_span
from harness.contract.scenario import Scenario
from harness.evaluate.metrics import applied_commands, pair_states_references
from harness.evaluate.verdict import FAIL, PASS, SKIP, Check
from harness.log.reader import RunLog
from harness.model.metric_samples import STATE_SAMPLES, Arm, States, StateSample


def _latency(log: RunLog) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ap = applied_commands(log)
    return ap.at_ns, ap.latency_ns / 1e9, ap.command_seq


def _error_events(log: RunLog) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows = [i for i, (_t, _s, e) in enumerate(log.events) if e.severity == vocab.ERROR]
    stamps = np.array([log.events[i][-1].stamp_ns for i in rows], dtype=np.int64)
    return stamps, np.ones(len(rows)), np.array(rows, dtype=np.int64)


# the metrics made from the log alone (not per state): name -> (stamp ns, value, what it is of) of each sample
LOG_SERIES: dict[str, Callable[[RunLog], tuple[np.ndarray, np.ndarray, np.ndarray]]] = {
    "latency": _latency,  # of: the applied command's seq
    "error_events": _error_events,  # of: the event's row in RunLog.events
}


@dataclass
class Series:
    """One metric's samples over the whole run, in time order."""

    t: np.ndarray  # run time, s
    v: np.ndarray  # in the metric's own unit
    of: np.ndarray  # what each is of: a state's seq (per state), else as LOG_SERIES says


def _state_series(log: RunLog, robot, sample: StateSample) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A per-state metric's sample of each logged state (each answered one, when it reads the reference)."""
    st = log.states
    if sample.reference:
        si, ri = pair_states_references(log)
        states = States(st.q[si], st.dq[si], st.effort[si], log.references.q[ri], log.references.ee[ri])
    else:
        si = np.arange(len(st.stamp_ns))
        states = States(st.q, st.dq, st.effort)
    v = np.asarray(sample.fn(Arm(robot), states), dtype=float) if len(si) else np.zeros(0)
    return st.stamp_ns[si], v, st.seq[si]


def metric_series(log: RunLog, robot, metric: str, t0_ns: int) -> Series:
    """One metric's samples over the whole run, times from ``t0_ns`` (the first state)."""
    if metric in LOG_SERIES:
        t, v, of = LOG_SERIES[metric](log)
    elif metric in STATE_SAMPLES:
        t, v, of = _state_series(log, robot, STATE_SAMPLES[metric])
    else:
        raise ValueError(f"metric {metric!r} has no sample per state (harness.model.metric_samples) and no series "
                         "of the log (LOG_SERIES)")
    t = (np.asarray(t, dtype=np.int64) - t0_ns) / 1e9
    order = np.argsort(t, kind="stable")
    return Series(t[order], np.asarray(v, dtype=float)[order], np.asarray(of, dtype=np.int64)[order])


def log_onsets(log: RunLog, scenario: Scenario, t0_ns: int) -> Onsets:
    """The disturbance onsets the plant reported in the log, in run time."""
    onsets = Onsets(scenario.disturbances)
    for t, kind in sorted(((e.stamp_ns - t0_ns) / 1e9, e.detail) for _t, _s, e in log.events
                          if e.kind == vocab.DISTURBANCE_ONSET):
        onsets.add(t, kind)
    return onsets


@dataclass
class Judged:
    """One criterion judged on a log: the samples in its window, their value and its grade."""

    criterion: Criterion
    skipped: str | None  # why nothing was judged (its window never opened); None when judged
    inside: Series | None = None  # the samples of its window
    value: float = math.nan  # in the metric's own unit
    grade: Grade | None = None
    stop: wire.Event | None = None  # the plant's criterion_failed event naming it: a FAILURE whatever the samples
    stop_at_s: float | None = None  # that event's run time

    def first_failure(self) -> tuple[float | None, str | None]:
        """Where a failed max or min first failed: the first sample past the failure bound. A mean, an RMS or
        a percentile fails as a whole: no time (None)."""
        c, s = self.criterion, self.inside
        fail = c.failure_bound
        if s is not None and c.how in ("max", "min"):
            bad = np.flatnonzero([not fail.holds(x) for x in s.v])
            if len(bad):
                i = int(bad[0])
                return float(s.t[i]), f"{c.metric} = {c.shown(float(s.v[i]))}"
        return None, None


class Judge:
    """Judges criteria on one log, each metric's series made once for all of them."""

    def __init__(self, log: RunLog, scenario: Scenario, robot, t0_ns: int) -> None:
        self.log, self.scenario, self.robot, self.t0_ns = log, scenario, robot, t0_ns
        self.onsets = log_onsets(log, scenario, t0_ns)
        self.stopped = {e.detail.split(":", 1)[0]: e for _t, _s, e in log.events if e.kind == vocab.CRITERION_FAILED}
        self._series: dict[str, Series] = {}

    def series(self, metric: str) -> Series:
        if metric not in self._series:
            self._series[metric] = metric_series(self.log, self.robot, metric, self.t0_ns)
        return self._series[metric]

    def judge(self, c: Criterion) -> Judged:
        span = window_span(c, self.onsets, self.scenario.duration_s)
        if isinstance(span, str):
            return Judged(c, span)
        s = self.series(c.metric)
        # a window open from run time 0 takes in what the log holds before the first state (an error event at
        # start-up): the run's start is before its first state
        opens = -math.inf if span[0] <= 0 else span[0] - 1e-9
        inside = (s.t >= opens) & (s.t < span[1] - 1e-9)
        win = Series(s.t[inside], s.v[inside], s.of[inside])
        value = reduce_series(win.v, c.how)
        stop = self.stopped.get(c.label)
        at = None if stop is None else (stop.stamp_ns - self.t0_ns) / 1e9
        return Judged(c, None, win, value, c.grade(value), stop, at)


def criterion_check(j: Judged) -> Check:
    """A criterion's ``Check``: its grade, the value in the unit its bound was written in, where it failed."""
    c = j.criterion
    common = dict(unit=c.unit, optional=c.optional, expected=c.expected())
    if j.skipped is not None:
        return Check(c.label, SKIP, j.skipped, **common)
    what = f"{c.metric} {c.how} {c.window.describe()} = {c.shown(j.value)}"
    if j.stop is not None:
        return Check(c.label, FAIL, f"the plant stopped the arm: {j.stop.detail}", j.value, _limit(c),
                     at_s=j.stop_at_s, where="criterion_failed event", **common)
    if j.grade == FAILURE:
        at, where = j.first_failure()
        return Check(c.label, FAIL, f"{what}: FAILURE (expected {c.expected()})", j.value, _limit(c), at_s=at,
                     where=where, **common)
    return Check(c.label, PASS, f"{what}: {j.grade.upper()} (expected {c.expected()})", j.value, _limit(c),
                 acceptable=j.grade == ACCEPTABLE, **common)


def judge_criteria(log: RunLog, scenario: Scenario, robot, t0_ns: int, judge: Judge | None = None) -> list[Check]:
    """One Check per criterion of ``scenario``, in its order."""
    judge = judge or Judge(log, scenario, robot, t0_ns)
    return [criterion_check(judge.judge(c)) for c in scenario.criteria]


def _limit(c: Criterion) -> float:
    b = c.success_bound
    return b.lo if b.lower else b.hi
