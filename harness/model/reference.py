"""Solving a scenario's path into its joint reference (IK once, before any process starts)."""

from __future__ import annotations

import collections
import dataclasses
from pathlib import Path

import numpy as np

from harness.contract.reference import JointReference, read_reference, reference_times
from harness.contract.scenario import Scenario
from harness.model.ik import joint_reference
from harness.model.robots import Robot, load_robot

# A long-lived process (a suite's worker) solves each (robot, path, time grid, start) once: a nightly runs
# every path under several disturbances and controllers, and the IK is most of a run's preparation
SOLVED_KEPT = 16
_solved: collections.OrderedDict[tuple, tuple[Robot, JointReference]] = collections.OrderedDict()


def compute_reference(scenario: Scenario) -> JointReference:
    # an initial pose is where the path starts from (a hold path holds it; a figure's IK starts there)
    q_start = None if scenario.initial is None else tuple(float(v) for v in scenario.initial.q)
    robot = load_robot(scenario.robot)  # one object per robot and content (its own cache)
    key = (id(robot), scenario.path.model_dump_json(), scenario.n_steps, scenario.control_rate_hz, q_start)
    hit = _solved.get(key)
    if hit is None or hit[0] is not robot:
        t = reference_times(scenario.n_steps, scenario.control_rate_hz)
        hit = _solved[key] = (robot, joint_reference(robot, scenario.path, t, None if q_start is None else
                                                     np.array(q_start)))
        while len(_solved) > SOLVED_KEPT:
            _solved.popitem(last=False)
    _solved.move_to_end(key)
    # a copy: what a caller does to its reference stays its own
    return JointReference(*(getattr(hit[1], f.name).copy() for f in dataclasses.fields(JointReference)))


def load_reference(path: Path | None, scenario: Scenario) -> JointReference:
    """The runner's reference file, checked against the scenario; without one, solved here (a process on its own)."""
    if path is None:
        return compute_reference(scenario)
    ref = read_reference(path)
    if len(ref.t) != scenario.n_steps + 1:
        raise ValueError(f"{path}: reference has {len(ref.t)} samples, scenario needs {scenario.n_steps + 1}")
    return ref
