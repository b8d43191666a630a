"""The watch over the arm during a run, written once for every plant: the watchdog and the live criteria.

A plant tells it what happened (motion started, a command took effect, a stall of its own ended, a state
went out as measured) and asks it whether the arm must stop; how it stops (the sim's damped hold, the
bridge's damped stop) is the plant's. The watchdog counts on the arm's clock (plant time in lockstep,
the ticks or the robot's cycles in realtime) from the start of motion: whatever arrived, no command in
force for ``watchdog_ms`` leaves the arm uncontrolled, so the run stops and it is the controller's failure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.contract import vocabulary as vocab
from harness.contract.reference import JointReference
from harness.contract.scenario import Scenario
from harness.model.monitor import CriterionMonitor
from harness.model.robots import Robot


@dataclass(frozen=True)
class Stop:
    """Why the arm must stop now: the event's kind and its words."""

    kind: str
    detail: str


class ArmWatch:
    def __init__(self, scenario: Scenario, robot: Robot, reference: JointReference, extra: dict) -> None:
        """``extra``: the final status's extra counters, where a watchdog stop leaves its silence."""
        self.limit_ns = int(scenario.watchdog_limit_ms * 1e6)
        self.monitor = CriterionMonitor(scenario, robot, reference)
        self.extra = extra
        self.started_ns = 0  # the start of motion
        self.fresh_ns: int | None = None  # when the newest command took effect
        self.excused_ns = 0  # the end of the plant's own last stall: the watchdog counts from here at the earliest
        self.failed: str | None = None  # a terminate_on_failure criterion's failure, once one failed

    def start(self, now_ns: int) -> None:
        self.started_ns = now_ns

    def fresh(self, now_ns: int) -> None:
        """A command took effect."""
        self.fresh_ns = now_ns

    def excuse(self, until_ns: int) -> None:
        """The plant's own stall ended at ``until_ns``: the silence before it is not the controller's."""
        self.excused_ns = until_ns

    def silence_ns(self, now_ns: int) -> int:
        """How long the arm has gone without a fresh command, as the watchdog counts it."""
        return now_ns - max(self.started_ns if self.fresh_ns is None else self.fresh_ns, self.excused_ns)

    def overdue(self, now_ns: int) -> bool:
        return self.silence_ns(now_ns) > self.limit_ns

    def watchdog(self, silence_ns: int, *, what: str = "no fresh command", clock: str = "", why: str = "",
                 then: str) -> Stop:
        """The watchdog's stop after ``silence_ns`` (recorded in the final status): ``what`` was missing, on
        which ``clock``, ``why`` if known, and what the plant does ``then``."""
        self.extra["watchdog_silence_ms"] = silence_ns / 1e6
        return Stop(vocab.WATCHDOG, f"{what} for {silence_ns / 1e6:.1f} ms{clock} "
                                    f"(limit {self.limit_ns / 1e6:.0f} ms{why}): {then}")

    def judge(self, k: int, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> None:
        """The live criteria on state ``k`` as it went out (the log's samples, so the stop and the log's verdict
        agree); the first failure is kept."""
        if self.failed is None:
            self.failed = self.monitor.observe(k, q, dq, tau)

    def criterion_stop(self) -> Stop | None:
        return None if self.failed is None else Stop(vocab.CRITERION_FAILED, self.failed)
