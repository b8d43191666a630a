"""Operating points of a pose-scheduled model: the few poses along a reference its MPC is built at.

A scheduled momentum model's A changes with the pose (its q rows are q+ = q + dt M(q)^-1 p). The condensed
MPC (controller.blocks.mpc.LinearMpc) takes about 20 ms to build (measured: 19 ms for 6 joints, N = 38, S = 20, with
another job on the machine), more than a control period, so it is built before the
run at operating points: poses of the reference whose inverse inertia differs from every point already kept by
more than ``TOLERANCE`` on some joint. Each step then plans with the point nearest the measured pose, and stays
on the one it has while that is within the tolerance (no switching back and forth on a boundary). This is the
classic gain schedule; the points are where the reference goes, so a path that stays in one region of the
workspace needs one or two, and a disturbance that pushes the arm off the path gets the nearest one.
"""

from __future__ import annotations

import numpy as np

TOLERANCE = 0.15  # the largest relative difference of a joint's M(q)^-1 diagonal from its operating point's
MAX_POINTS = 12  # more would be wanted only by a reference sweeping the workspace: the tolerance widens instead


def gain_distance(g: np.ndarray, points: np.ndarray) -> np.ndarray:
    """max_j |log(g_j / point_j)| of a diagonal ``g`` (m,) against each point's (P, m): 0.14 is 15 % apart."""
    return np.max(np.abs(np.log(g[None, :] / points)), axis=1)


def operating_points(diagonals: np.ndarray, tolerance: float = TOLERANCE,
                     max_points: int = MAX_POINTS) -> tuple[list[int], float]:
    """Indices into ``diagonals`` (T, m), the M(q)^-1 diagonals along a reference, of the poses to build the
    MPC at, first pose first; and the tolerance that kept them at most ``max_points`` (``tolerance``, widened
    by half again until it does)."""
    if len(diagonals) == 0:
        raise ValueError("no reference poses to schedule the model over")
    if np.any(diagonals <= 0):
        raise ValueError("an inverse inertia with a non-positive diagonal: not a mass matrix")
    while True:
        limit = np.log1p(tolerance)
        kept = [0]
        for i in range(1, len(diagonals)):
            if np.min(gain_distance(diagonals[i], diagonals[kept])) > limit:
                kept.append(i)
                if len(kept) > max_points:
                    break
        if len(kept) <= max_points:
            return kept, tolerance
        tolerance *= 1.5


def choose(g: np.ndarray, points: np.ndarray, current: int, tolerance: float) -> int:
    """The operating point to plan with at a pose whose M(q)^-1 diagonal is ``g``: ``current`` while it is
    within ``tolerance``, else the nearest."""
    d = gain_distance(g, points)
    if d[current] <= np.log1p(tolerance):
        return current
    return int(np.argmin(d))
