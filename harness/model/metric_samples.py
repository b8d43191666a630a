"""The sample function of each per-state metric (harness.contract.criterion_metrics, ``per="state"``), by name.

One function makes a metric's sample of one state (1-D arrays: the plant, live, harness.model.monitor) or of
many (one row per state: a log's judgement, harness.evaluate.criteria), so the plant's stop and the log's
verdict read the same numbers. A function reduces over the last axis only, so one definition serves both.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Callable

import numpy as np

from harness.contract.criterion_metrics import METRICS, STATE
from harness.model.dynamics import PinRobot, ee_position, pin_robot
from harness.model.robots import Robot


@dataclass
class States:
    """One state (1-D arrays) or many (rows), with the reference answering each (None where a metric does not
    read it: a log judges it on every state then, answered or not)."""

    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray  # the torque in force (the state's effort)
    q_ref: np.ndarray | None = None
    ee_ref: np.ndarray | None = None


class Arm:
    """The robot a sample may need: its forward kinematics, the pinocchio model built on first use."""

    def __init__(self, robot: Robot) -> None:
        self.robot = robot

    @cached_property
    def pin(self) -> PinRobot:
        return pin_robot(self.robot)

    def ee(self, q: np.ndarray) -> np.ndarray:
        """The end effector's position of one q, (3,), or of each row, (N, 3)."""
        if q.ndim == 1:
            return ee_position(self.pin, q)
        return np.array([ee_position(self.pin, x) for x in q]).reshape(len(q), 3)


SampleFn = Callable[[Arm, States], "np.ndarray | float"]


@dataclass(frozen=True)
class StateSample:
    fn: SampleFn
    reference: bool  # reads q_ref or ee_ref: a log judges only the states a reference answers


STATE_SAMPLES: dict[str, StateSample] = {}


def state_sample(name: str, *, reference: bool) -> Callable[[SampleFn], SampleFn]:
    """Registers the decorated function as the sample of metric ``name``, which must be defined per state."""

    def register(fn: SampleFn) -> SampleFn:
        m = METRICS.get(name)
        if m is None or m.per != STATE:
            raise ValueError(f"metric {name!r} is not defined per state in harness.contract.criterion_metrics")
        if name in STATE_SAMPLES:
            raise ValueError(f"metric {name!r} has two sample functions")
        STATE_SAMPLES[name] = StateSample(fn, reference)
        return fn

    return register


def sample_of(name: str) -> StateSample:
    """The sample of metric ``name``; ValueError for one without (a batch-only metric, or an unknown name)."""
    s = STATE_SAMPLES.get(name)
    if s is None:
        raise ValueError(f"metric {name!r} has no sample per state (harness.model.metric_samples)")
    return s


@state_sample("ee_error", reference=True)
def _ee_error(arm: Arm, s: States) -> np.ndarray:
    return np.linalg.norm(arm.ee(s.q) - s.ee_ref, axis=-1)


@state_sample("joint_error", reference=True)
def _joint_error(arm: Arm, s: States) -> np.ndarray:
    return np.abs(s.q - s.q_ref).max(axis=-1)


@state_sample("joint_speed", reference=False)
def _joint_speed(arm: Arm, s: States) -> np.ndarray:
    return np.abs(s.dq).max(axis=-1)


@state_sample("torque", reference=False)
def _torque(arm: Arm, s: States) -> np.ndarray:
    return np.abs(s.tau).max(axis=-1)
