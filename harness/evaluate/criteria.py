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

from typing import Callable

import numpy as np

from harness.contract import vocabulary as vocab
from harness.contract.criteria import ACCEPTABLE, FAILURE, Criterion, Onsets, reduce_series, window_span
from harness.contract.scenario import Scenario
from harness.evaluate.metrics import applied_commands, pair_states_references
from harness.evaluate.verdict import FAIL, PASS, SKIP, Check
from harness.log.reader import RunLog
from harness.model.metric_samples import STATE_SAMPLES, Arm, States, StateSample


def _latency(log: RunLog) -> tuple[np.ndarray, np.ndarray]:
    ap = applied_commands(log)
    return ap.at_ns, ap.latency_ns / 1e9


def _error_events(log: RunLog) -> tuple[np.ndarray, np.ndarray]:
    ev = [e for _t, _s, e in log.events if e.severity == vocab.ERROR]
    return np.array([e.stamp_ns for e in ev], dtype=np.int64), np.ones(len(ev))


# the metrics made from the log alone (not per state): name -> (stamp ns, value) of each sample
LOG_SERIES: dict[str, Callable[[RunLog], tuple[np.ndarray, np.ndarray]]] = {
    "latency": _latency,
    "error_events": _error_events,
}


def _state_series(log: RunLog, robot, sample: StateSample) -> tuple[np.ndarray, np.ndarray]:
    """A per-state metric's sample of each logged state (each answered one, when it reads the reference)."""
    st = log.states
    if sample.reference:
        si, ri = pair_states_references(log)
        states = States(st.q[si], st.dq[si], st.effort[si], log.references.q[ri], log.references.ee[ri])
        t = st.stamp_ns[si]
    else:
        states, t = States(st.q, st.dq, st.effort), st.stamp_ns
    return t, (np.asarray(sample.fn(Arm(robot), states), dtype=float) if len(t) else np.zeros(0))


def metric_series(log: RunLog, robot, metric: str, t0_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """(run time s, value) of one metric over the whole run, in time order."""
    if metric in LOG_SERIES:
        t, v = LOG_SERIES[metric](log)
    elif metric in STATE_SAMPLES:
        t, v = _state_series(log, robot, STATE_SAMPLES[metric])
    else:
        raise ValueError(f"metric {metric!r} has no sample per state (harness.model.metric_samples) and no series "
                         "of the log (LOG_SERIES)")
    t = (np.asarray(t, dtype=np.int64) - t0_ns) / 1e9
    order = np.argsort(t, kind="stable")
    return t[order], np.asarray(v, dtype=float)[order]


def log_onsets(log: RunLog, scenario: Scenario, t0_ns: int) -> Onsets:
    """The disturbance onsets the plant reported in the log, in run time."""
    onsets = Onsets(scenario.disturbances)
    for t, kind in sorted(((e.stamp_ns - t0_ns) / 1e9, e.detail) for _t, _s, e in log.events
                          if e.kind == vocab.DISTURBANCE_ONSET):
        onsets.add(t, kind)
    return onsets


def judge_criteria(log: RunLog, scenario: Scenario, robot, t0_ns: int):
    """One Check per criterion of ``scenario``, in its order."""
    onsets = log_onsets(log, scenario, t0_ns)
    stopped = {e.detail.split(":", 1)[0]: e for _t, _s, e in log.events if e.kind == vocab.CRITERION_FAILED}
    series: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    out = []
    for c in scenario.criteria:
        common = dict(unit=c.unit, optional=c.optional, expected=c.expected())
        span = window_span(c, onsets, scenario.duration_s)
        if isinstance(span, str):
            out.append(Check(c.label, SKIP, span, **common))
            continue
        if c.metric not in series:
            series[c.metric] = metric_series(log, robot, c.metric, t0_ns)
        t, v = series[c.metric]
        inside = (t >= span[0] - 1e-9) & (t < span[1] - 1e-9)
        value = reduce_series(v[inside], c.how)
        grade = c.grade(value)
        what = f"{c.metric} {c.how} {c.window.describe()} = {c.shown(value)}"
        stop = stopped.get(c.label)
        if stop is not None:
            out.append(Check(c.label, FAIL, f"the plant stopped the arm: {stop.detail}", value,
                             _limit(c), at_s=(stop.stamp_ns - t0_ns) / 1e9, where="criterion_failed event", **common))
            continue
        if grade == FAILURE:
            at, where = _first_failure(c, t[inside], v[inside])
            out.append(Check(c.label, FAIL, f"{what}: FAILURE (expected {c.expected()})", value, _limit(c), at_s=at,
                             where=where, **common))
        else:
            out.append(Check(c.label, PASS, f"{what}: {grade.upper()} (expected {c.expected()})", value, _limit(c),
                             acceptable=grade == ACCEPTABLE, **common))
    return out


def _limit(c: Criterion) -> float:
    b = c.success_bound
    return b.lo if b.lower else b.hi


def _first_failure(c: Criterion, t: np.ndarray, v: np.ndarray) -> tuple[float | None, str | None]:
    """Where a failed max or min first failed: the first sample past the failure bound. A mean, an RMS or
    a percentile fails as a whole: no time (None)."""
    fail = c.failure_bound
    if c.how in ("max", "min"):
        bad = np.flatnonzero([not fail.holds(x) for x in v])
        if len(bad):
            i = int(bad[0])
            return float(t[i]), f"{c.metric} = {c.shown(float(v[i]))}"
    return None, None
