"""The precomputed joint reference of a run, handed from the runner to its processes.

The runner solves the path's IK once (and fails before starting anything when
the path is unreachable); plant and controller load the result instead of
solving it again. Without a file they compute it from the scenario themselves,
so each process also runs on its own.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harness.paths import JointReference, joint_reference
from harness.robots import load_robot
from harness.scenario import Scenario


def reference_times(scenario: Scenario) -> np.ndarray:
    """One sample per control period, including the last instant of the run."""
    return np.arange(scenario.n_steps + 1) / scenario.control_rate_hz


def compute_reference(scenario: Scenario) -> JointReference:
    # an initial pose is where the path starts from (a hold path holds it; a figure's IK starts there)
    q_start = None if scenario.initial is None else scenario.initial.q
    return joint_reference(load_robot(scenario.robot), scenario.path, reference_times(scenario), q_start)


def save_reference(ref: JointReference, path: Path) -> None:
    np.savez(path, t=ref.t, q=ref.q, dq=ref.dq, ddq=ref.ddq, ee=ref.ee)


def load_reference(path: Path | None, scenario: Scenario) -> JointReference:
    if path is None:
        return compute_reference(scenario)
    with np.load(path) as f:
        ref = JointReference(t=f["t"], q=f["q"], dq=f["dq"], ddq=f["ddq"], ee=f["ee"])
    if len(ref.t) != scenario.n_steps + 1:
        raise ValueError(f"{path}: reference has {len(ref.t)} samples, scenario needs {scenario.n_steps + 1}")
    return ref
