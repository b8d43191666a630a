"""The scenario's ``terminate_on_failure`` criteria judged live, on each state the plant sends.

A plant (plant_sim, fr3_bridge) asks ``observe`` with every state it publishes, the same samples the log
will hold, so the plant's stop and the log's verdict (harness.evaluate.criteria) agree sample for sample.
Such a criterion is a max under an upper bound or a min over a lower one (harness.contract.criteria
refuses others), so one sample past the failure bound is a failure that no later sample can undo: the
plant stops the arm then, not at the end of the run. A metric's sample is its function in
harness.model.metric_samples, the one the log's judgement applies to the logged states.
"""

from __future__ import annotations

import numpy as np

from harness.contract.criteria import Criterion, Onsets, window_span
from harness.contract.reference import JointReference
from harness.contract.scenario import Scenario
from harness.model.metric_samples import Arm, States, StateSample, sample_of
from harness.model.robots import Robot


class CriterionMonitor:
    def __init__(self, scenario: Scenario, robot: Robot, reference: JointReference) -> None:
        self.watched: list[Criterion] = [c for c in scenario.criteria if c.terminate_on_failure]
        # each watched metric's sample, found now: a metric without one fails the plant's start, not a step
        self._samples: list[StateSample] = [sample_of(c.metric) for c in self.watched]
        self.onsets = Onsets(scenario.disturbances)
        self._duration = scenario.duration_s
        self._rate = scenario.control_rate_hz
        self._ref = reference
        self._arm = Arm(robot)
        self._state = States(np.zeros(0), np.zeros(0), np.zeros(0))  # refilled with each state's arrays

    def onset(self, t_s: float, kind: str) -> None:
        """The plant's report that a disturbance of ``kind`` started at run time ``t_s``."""
        self.onsets.add(t_s, kind)

    def observe(self, k: int, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> str | None:
        """State ``k`` (run time k / control rate) as sent: why the run must stop now, else None."""
        if not self.watched:
            return None
        t = k / self._rate
        j = min(k, len(self._ref.q) - 1)
        for c, sample in zip(self.watched, self._samples):
            span = window_span(c, self.onsets, self._duration)
            if isinstance(span, str) or not span[0] - 1e-9 <= t < span[1] - 1e-9:
                continue
            v = self._value(sample, j, q, dq, tau)
            if not c.failure_bound.holds(v):
                return (f"{c.label}: {c.metric} = {c.shown(v)} at t={t:.3f} s, past {c.failure_bound.text} "
                        f"({c.window.describe()}): the arm is stopped")
        return None

    def sample(self, metric: str, j: int, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> float:
        """``metric``'s sample of the state (q, dq, tau) against reference sample ``j``; ValueError for a metric
        without a sample per state."""
        return self._value(sample_of(metric), j, q, dq, tau)

    def _value(self, sample: StateSample, j: int, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> float:
        s = self._state
        s.q, s.dq, s.tau, s.q_ref, s.ee_ref = q, dq, tau, self._ref.q[j], self._ref.ee[j]
        return float(sample.fn(self._arm, s))
