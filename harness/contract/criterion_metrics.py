"""The metrics a criterion can name: each one's name, unit, default reduction and what one sample is.

This is the one list of them. The scenario schema's ``metric`` literal and ``METRICS`` come from it
(harness.contract.criteria), and each metric's samples are made in one place by its kind:

- one sample per state the plant sent (``per="state"``): a function of that state and the reference
  answering it, ``harness.model.metric_samples`` (keyed by name). The plant calls it on each state it
  sends (live: ``terminate_on_failure``), and a log's judgement calls it on the logged states, so both
  see the same numbers;
- one per applied command or per event: made from the log alone, ``harness.evaluate.criteria.LOG_SERIES``
  (keyed by name); batch only, the plant cannot judge it as the run goes.

A name defined here without its sample function (or log series) is refused where it would be judged;
``tests/test_criteria.py`` checks that every name has one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# what a unit measures -> {unit: its value in the metric's own unit}
UNITS: dict[str, dict[str, float]] = {
    "m": {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6},
    "rad": {"rad": 1.0, "mrad": 1e-3, "deg": math.pi / 180},
    "rad/s": {"rad/s": 1.0, "deg/s": math.pi / 180},
    "s": {"s": 1.0, "ms": 1e-3, "us": 1e-6},
    "Nm": {"Nm": 1.0},
    "": {"": 1.0, "%": 1e-2},
}

STATE = "state"  # one sample per state the plant sent: judged live and in the log
PER = (STATE, "applied command", "event")


@dataclass(frozen=True)
class Metric:
    name: str
    unit: str  # its own unit (a key of UNITS): samples, values and bounds are in it
    reduce: str  # the default reduction
    per: str  # what one sample is (PER)
    doc: str

    @property
    def live(self) -> bool:
        """The plant can judge it on each state it sends (``terminate_on_failure``)."""
        return self.per == STATE


METRICS: dict[str, Metric] = {}


def define(m: Metric) -> Metric:
    """Adds ``m`` to ``METRICS``; a name taken twice, a unit or a kind of sample unknown is a bug here."""
    if m.name in METRICS:
        raise ValueError(f"metric {m.name!r} is defined twice")
    if m.unit not in UNITS:
        raise ValueError(f"metric {m.name!r}: unit {m.unit!r} is none of {sorted(UNITS)}")
    if m.per not in PER:
        raise ValueError(f"metric {m.name!r}: per {m.per!r} is none of {PER}")
    METRICS[m.name] = m
    return m


define(Metric("ee_error", "m", "rms", STATE, "|FK(q) - ee_ref|, q as measured, ee_ref the reference for that state"))
define(Metric("joint_error", "rad", "rms", STATE, "max over joints of |q_j - q_ref_j|"))
define(Metric("joint_speed", "rad/s", "max", STATE, "max over joints of |dq_j| as measured"))
define(Metric("torque", "Nm", "max", STATE, "max over joints of |tau_j|, the torque in force (state effort)"))
define(Metric("latency", "s", "p99", "applied command", "state sampled -> its command's torque in force"))
define(Metric("error_events", "", "count", "event", "events of severity error (watchdog, timeout, refusal, ...)"))
