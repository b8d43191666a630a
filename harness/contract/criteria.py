"""Criteria: what a scenario expects of a run, each judged on its own, SUCCESS, ACCEPTABLE or FAILURE.

A criterion names a metric (a series over the run: one value per state, per applied command or per
event, ``METRICS``: harness.contract.criterion_metrics), how the series in its window becomes one number (``reduce``), the bound for
SUCCESS and, optionally, a looser one for ACCEPTABLE::

    criteria:
      - name: tracking
        metric: ee_error          # |FK(q) - ee_ref| per state, m
        reduce: rms
        success: "<= 5 mm"
        acceptable: "<= 10 mm"
      - metric: ee_error
        reduce: max
        success: "<= 30 mm"
        window: {after: onset, eventually_within_s: 1.0}   # back within 30 mm at most 1 s after the onset
        terminate_on_failure: true                          # the plant stops the arm the moment it fails

A bound is ``"<= X unit"``, ``"< X"``, ``">= X"``, ``"> X"``, ``"A..B unit"`` (inclusive) or a bare number
(``<=`` in the metric's own unit); the unit must measure what the metric measures (``UNITS``).

The window (``Window``) is the whole run, or starts at the first disturbance onset (``after: onset``) or at
disturbance ``i``'s (``after: i``), ``delay_s`` later, and lasts ``for_s`` (default: to the end).
``eventually_within_s: T`` asks that the bound is met from at most T after the window opens to its end:
the series is judged over [start + T, end].

Grades combine into the run's verdict (harness.evaluate.checks.run_verdict): FAILURE if any criterion that
is not ``optional`` fails, else ACCEPTABLE if any is acceptable or an optional one fails, else SUCCESS.
This module is the schema only; harness.evaluate.criteria judges a log, harness.model.monitor a live run.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import Field, PrivateAttr, model_validator

from enum import StrEnum
from harness.contract.criterion_metrics import METRICS, UNITS
from harness.contract.strict import MAX_WAIT_S, Strict



class Grade(StrEnum):
    """A criterion's grade (strings: the logs and reports hold the values)."""

    SUCCESS = "success"
    ACCEPTABLE = "acceptable"
    FAILURE = "failure"


SUCCESS, ACCEPTABLE, FAILURE = Grade.SUCCESS, Grade.ACCEPTABLE, Grade.FAILURE

# the schema's names of metrics, from the one list of them (harness.contract.criterion_metrics)
MetricName = Literal[tuple(METRICS)]  # type: ignore[valid-type]

Reduce = Literal["max", "min", "mean", "rms", "final", "p50", "p95", "p99", "count", "sum"]


def reduce_series(values: np.ndarray, how: str) -> float:
    """One number of a window's samples (NaN for an empty window, except count and sum: 0)."""
    if how == "count":
        return float(len(values))
    if how == "sum":
        return float(np.sum(values)) if len(values) else 0.0
    if not len(values):
        return math.nan
    if how == "max":
        return float(np.max(values))
    if how == "min":
        return float(np.min(values))
    if how == "mean":
        return float(np.mean(values))
    if how == "rms":
        return float(np.sqrt(np.mean(np.square(values))))
    if how == "final":
        return float(values[-1])
    return float(np.percentile(values, float(how[1:])))


_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_BOUND = re.compile(rf"^\s*(?:(?P<op><=|<|>=|>)\s*(?P<x>{_NUMBER})|(?P<lo>{_NUMBER})\s*\.\.\s*(?P<hi>{_NUMBER}))"
                    rf"\s*(?P<unit>[^\s\d].*?)?\s*$")


@dataclass(frozen=True)
class Bound:
    """``op`` one of <=, <, >=, >, range; values in the metric's own unit; ``text`` as the user wrote it."""

    op: str
    lo: float
    hi: float
    text: str
    unit: str = ""  # the unit it was written in, and its value in the metric's own unit: how reports show values
    scale: float = 1.0

    def holds(self, v: float) -> bool:
        if not math.isfinite(v):
            return False
        return {"<=": v <= self.hi, "<": v < self.hi, ">=": v >= self.lo, ">": v > self.lo,
                "range": self.lo <= v <= self.hi}[self.op]

    @property
    def upper(self) -> bool:
        """Whether it only caps the value (a larger sample can only make a max worse)."""
        return self.op in ("<=", "<")

    @property
    def lower(self) -> bool:
        return self.op in (">=", ">")


def parse_bound(raw: str | float, unit: str) -> Bound:
    """A bound of a metric measured in ``unit``; ValueError saying what is wrong."""
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        if not math.isfinite(raw):
            raise ValueError(f"{raw!r} is not a finite bound")
        return Bound("<=", -math.inf, float(raw), f"<= {raw:g} {unit}".strip(), unit)
    m = _BOUND.match(str(raw))
    if not m:
        raise ValueError(f"{raw!r} is not a bound: write '<= 5 mm', '>= 0.5', '2..3 mm' or a number")
    scales = UNITS[unit]
    u = (m["unit"] or "").strip()
    if u not in scales:
        known = ", ".join(repr(k) for k in scales if k) or "none (a count)"
        raise ValueError(f"unit {u!r} in {raw!r} does not measure {unit or 'a count'}: use {known}")
    s = scales[u]
    numbers = [float(m[k]) for k in ("x", "lo", "hi") if m[k] is not None]
    if not all(math.isfinite(x * s) for x in numbers):  # "1e400" reads as infinity: no bound at all
        raise ValueError(f"{raw!r}: its number is beyond a float's range (about 1.8e308): write a finite bound")
    if m["op"]:
        x = float(m["x"]) * s
        return Bound(m["op"], x, x, str(raw).strip(), u, s)
    lo, hi = float(m["lo"]) * s, float(m["hi"]) * s
    if hi < lo:
        raise ValueError(f"{raw!r}: the range's end is below its start")
    return Bound("range", lo, hi, str(raw).strip(), u, s)


class Window(Strict):
    """When a criterion judges (module docstring)."""

    after: Literal["start", "onset"] | int = Field("start", description="start: the run's start; onset: the first "
                                                   "disturbance onset; i: disturbance i's onset (0-based)")
    delay_s: float = Field(0.0, ge=0, le=MAX_WAIT_S, description="the window opens this long after that")
    for_s: float | None = Field(None, gt=0, le=MAX_WAIT_S, description="and lasts this long (default: to the end "
                                "of the run)")
    eventually_within_s: float | None = Field(None, gt=0, le=MAX_WAIT_S, description="the bound must hold from at "
                                              "most this long after the window opens to its end")

    @model_validator(mode="after")
    def _judges_something(self):
        if self.for_s is not None and self.eventually_within_s is not None and self.eventually_within_s >= self.for_s:
            raise ValueError(f"eventually_within_s ({self.eventually_within_s:g}) is not under for_s ({self.for_s:g}): "
                             "the window would end before anything in it is judged")
        return self

    def describe(self) -> str:
        start = ("the start" if self.after == "start" else "the first onset" if self.after == "onset"
                 else f"disturbance {self.after}'s onset")
        s = f"from {start}" + (f" + {self.delay_s:g} s" if self.delay_s else "")
        if self.for_s is not None:
            s += f" for {self.for_s:g} s"
        if self.eventually_within_s is not None:
            s += f", met within {self.eventually_within_s:g} s and after"
        return s


class Criterion(Strict):
    """One expectation of the run (module docstring)."""

    name: str | None = Field(None, pattern=r"^[A-Za-z0-9_.-]+$", description="default: <metric>_<reduce>")
    metric: MetricName
    reduce: Reduce | None = Field(None, description="default: the metric's own (METRICS)")
    success: str | float = Field(..., description="the bound for SUCCESS, e.g. '<= 5 mm'")
    acceptable: str | float | None = Field(None, description="a looser bound for ACCEPTABLE")
    window: Window = Window()
    optional: bool = Field(False, description="its failure makes the run ACCEPTABLE at worst, not a FAILURE")
    terminate_on_failure: bool = Field(False, description="the plant stops the arm the moment it fails "
                                       "(reduce max with an upper bound or min with a lower one)")
    _success: Bound = PrivateAttr()
    _acceptable: Bound | None = PrivateAttr(None)

    @model_validator(mode="after")
    def _bounds(self):
        info = METRICS[self.metric]
        self._success = parse_bound(self.success, info.unit)
        self._acceptable = None if self.acceptable is None else parse_bound(self.acceptable, info.unit)
        if self.terminate_on_failure:
            fail = self.failure_bound
            if not info.live:
                raise ValueError(f"terminate_on_failure: the plant cannot compute {self.metric} as the run goes; "
                                 f"it can for {', '.join(k for k, v in METRICS.items() if v.live)}")
            if not ((self.how == "max" and fail.upper) or (self.how == "min" and fail.lower)):
                raise ValueError("terminate_on_failure needs a failure that is final the moment it happens: "
                                 "reduce max with a '<=' bound, or min with '>='")
        return self

    @property
    def how(self) -> str:
        return self.reduce or METRICS[self.metric].reduce

    @property
    def label(self) -> str:
        return self.name or f"{self.metric}_{self.how}"

    @property
    def unit(self) -> str:
        return METRICS[self.metric].unit

    @property
    def success_bound(self) -> Bound:
        return self._success

    @property
    def acceptable_bound(self) -> Bound | None:
        return self._acceptable

    @property
    def failure_bound(self) -> Bound:
        """The bound whose miss is a FAILURE: the acceptable one if given, else the success one."""
        return self._acceptable or self._success

    def grade(self, value: float) -> Grade:
        if self._success.holds(value):
            return SUCCESS
        if self._acceptable is not None and self._acceptable.holds(value):
            return ACCEPTABLE
        return FAILURE

    def shown(self, value: float) -> str:
        """``value`` (the metric's own unit) in the unit the success bound was written in."""
        b = self._success
        return f"{value / b.scale:.4g} {b.unit}".strip() if math.isfinite(value) else "no data"

    def expected(self) -> str:
        """The bounds as written, for reports: '<= 5 mm (acceptable <= 10 mm)'."""
        s = self._success.text
        return s + (f" (acceptable {self._acceptable.text})" if self._acceptable is not None else "")


class Onsets:
    """Which disturbance started when, from the plant's reports of onsets (a kind at a time, in time order).

    The k-th report of a kind is the k-th disturbance of that kind to start: in the order of their
    ``onset_s``, the list's order among equals. The plant (live) and a log's events (after the fact) feed
    the same reports, so both place a window alike."""

    def __init__(self, disturbances: list) -> None:
        self._order = sorted(range(len(disturbances)), key=lambda i: (disturbances[i].onset_s, i))
        self._kinds = [d.kind for d in disturbances]
        self.first: float | None = None
        self.of: dict[int, float] = {}  # disturbance index -> its onset, run time s

    def add(self, t_s: float, kind: str) -> None:
        """A report; one that is none of the scenario's disturbances (judging a log by another scenario) is
        not an onset."""
        i = next((i for i in self._order if self._kinds[i] == kind and i not in self.of), None)
        if i is not None:
            self.of[i] = t_s
            self.first = t_s if self.first is None else min(self.first, t_s)


def earliest_judged(c: Criterion, onsets_s: list[float]) -> float | None:
    """The earliest run time what ``c`` judges can start, from each disturbance's earliest onset (its
    ``onset_s``; a condition onset is watched from then); None when it waits for an onset the scenario
    lacks (then it is skipped, which a matrix's no-disturbance cell relies on). The scenario refuses a
    criterion whose earliest start is past the run's end: it could only ever be skipped."""
    w = c.window
    if w.after == "start":
        start = 0.0
    elif w.after == "onset":
        if not onsets_s:
            return None
        start = min(onsets_s)
    else:
        if not 0 <= w.after < len(onsets_s):
            return None
        start = onsets_s[w.after]
    return start + w.delay_s + (w.eventually_within_s or 0.0)


def window_span(c: Criterion, onsets: Onsets, duration_s: float) -> tuple[float, float] | str:
    """[start, end) in run time of what ``c`` judges, or why nothing (its onset has not come)."""
    w = c.window
    if w.after == "start":
        start = 0.0
    elif w.after == "onset":
        if onsets.first is None:
            return "no disturbance onset: the window never opened"
        start = onsets.first
    else:
        if w.after not in onsets.of:
            return f"disturbance {w.after} never started: the window never opened"
        start = onsets.of[w.after]
    start += w.delay_s
    end = start + w.for_s if w.for_s is not None else math.inf
    if w.eventually_within_s is not None:
        start += w.eventually_within_s
    if start >= min(end, duration_s + 1e-9):
        return f"the judged span starts at {start:g} s, past its end"
    return start, end
