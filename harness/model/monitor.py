"""The scenario's ``terminate_on_failure`` criteria judged live, on each state the plant sends.

A plant (plant_sim, fr3_bridge) asks ``observe`` with every state it publishes, the same samples the log
will hold, so the plant's stop and the log's verdict (harness.evaluate.criteria) agree sample for sample.
Such a criterion is a max under an upper bound or a min over a lower one (harness.contract.criteria
refuses others), so one sample past the failure bound is a failure that no later sample can undo: the
plant stops the arm then, not at the end of the run.
"""

from __future__ import annotations

import numpy as np

from harness.contract.criteria import Criterion, Onsets, window_span
from harness.contract.reference import JointReference
from harness.contract.scenario import Scenario
from harness.model.dynamics import ee_position, pin_robot
from harness.model.robots import Robot


class CriterionMonitor:
    def __init__(self, scenario: Scenario, robot: Robot, reference: JointReference) -> None:
        self.watched: list[Criterion] = [c for c in scenario.criteria if c.terminate_on_failure]
        self.onsets = Onsets(scenario.disturbances)
        self._duration = scenario.duration_s
        self._rate = scenario.control_rate_hz
        self._ref = reference
        self._pin = pin_robot(robot) if any(c.metric == "ee_error" for c in self.watched) else None

    def onset(self, t_s: float, kind: str) -> None:
        """The plant's report that a disturbance of ``kind`` started at run time ``t_s``."""
        self.onsets.add(t_s, kind)

    def observe(self, k: int, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> str | None:
        """State ``k`` (run time k / control rate) as sent: why the run must stop now, else None."""
        if not self.watched:
            return None
        t = k / self._rate
        j = min(k, len(self._ref.q) - 1)
        for c in self.watched:
            span = window_span(c, self.onsets, self._duration)
            if isinstance(span, str) or not span[0] - 1e-9 <= t < span[1] - 1e-9:
                continue
            v = self._sample(c.metric, j, q, dq, tau)
            if not c.failure_bound.holds(v):
                return (f"{c.label}: {c.metric} = {c.shown(v)} at t={t:.3f} s, past {c.failure_bound.text} "
                        f"({c.window.describe()}): the arm is stopped")
        return None

    def _sample(self, metric: str, j: int, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> float:
        if metric == "ee_error":
            return float(np.linalg.norm(ee_position(self._pin, q) - self._ref.ee[j]))
        if metric == "joint_error":
            return float(np.max(np.abs(q - self._ref.q[j])))
        if metric == "joint_speed":
            return float(np.max(np.abs(dq)))
        if metric == "torque":
            return float(np.max(np.abs(tau)))
        # METRICS says which metrics are online; one marked so without a sample here must not judge as another
        raise ValueError(f"metric {metric!r} has no live sample in the criterion monitor")
