"""Solving a scenario's path into its joint reference (IK once, before any process starts)."""

from __future__ import annotations

from pathlib import Path

from harness.contract.reference import JointReference, read_reference, reference_times
from harness.contract.scenario import Scenario
from harness.model.ik import joint_reference
from harness.model.robots import load_robot


def compute_reference(scenario: Scenario) -> JointReference:
    # an initial pose is where the path starts from (a hold path holds it; a figure's IK starts there)
    q_start = None if scenario.initial is None else scenario.initial.q
    t = reference_times(scenario.n_steps, scenario.control_rate_hz)
    return joint_reference(load_robot(scenario.robot), scenario.path, t, q_start)


def load_reference(path: Path | None, scenario: Scenario) -> JointReference:
    """The runner's reference file, checked against the scenario; without one, solved here (a process on its own)."""
    if path is None:
        return compute_reference(scenario)
    ref = read_reference(path)
    if len(ref.t) != scenario.n_steps + 1:
        raise ValueError(f"{path}: reference has {len(ref.t)} samples, scenario needs {scenario.n_steps + 1}")
    return ref
