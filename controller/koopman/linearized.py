"""Koopman models built from the rigid-body model instead of data: for tests and as a physics prior.

Around a pose q0 the momentum dynamics are q' = M0^-1 p, p' = tau - g(q) (slow
motion); with g(q) ~ g0 + G0 (q - q0) this is linear in z = [q, p, 1] once a
constant observable carries the affine part. The explicit twin (NLK's state
[q, dq]) has dq' = M0^-1 (tau - g(q)), so its input matrix depends on M0 — the
very coupling the momentum formulation avoids.
"""

from __future__ import annotations

import numpy as np

from controller.koopman.model import KoopmanModel
from harness.model.dynamics import gravity, mass_matrix, pin_robot
from harness.model.robots import Robot


def _gravity_jacobian(pr, q0: np.ndarray, h: float = 1e-6) -> np.ndarray:
    n = len(q0)
    J = np.zeros((n, n))
    for i in range(n):
        d = np.zeros(n)
        d[i] = h
        J[:, i] = (gravity(pr, q0 + d) - gravity(pr, q0 - d)) / (2 * h)
    return J


def linearized_model(robot: Robot, q0: np.ndarray, dt: float, kind: str = "momentum") -> KoopmanModel:
    """A model file's worth of (A, B, C, encoder) linearised at q0; kind 'momentum' or 'nlk'."""
    pr = pin_robot(robot)
    nq = robot.nq
    n = 2 * nq
    M0 = mass_matrix(pr, q0)
    Minv = np.linalg.inv(M0)
    g0 = gravity(pr, q0)
    G0 = _gravity_jacobian(pr, q0)
    N = n + 1  # one constant observable
    A = np.eye(N)
    B = np.zeros((N, nq))
    if kind == "momentum":
        A[:nq, nq:n] = dt * Minv
        A[nq:n, :nq] = -dt * G0
        A[nq:n, n] = -dt * (g0 - G0 @ q0)
        B[nq:n] = dt * np.eye(nq)
        state = "momentum"
    elif kind == "nlk":
        A[:nq, nq:n] = dt * np.eye(nq)
        A[nq:n, :nq] = -dt * Minv @ G0
        A[nq:n, n] = -dt * Minv @ (g0 - G0 @ q0)
        B[nq:n] = dt * Minv
        state = "explicit"
    else:
        raise ValueError(f"kind {kind!r}: expected 'momentum' or 'nlk'")
    C = np.hstack([np.eye(n), np.zeros((n, 1))])
    # one linear layer with zero weights and bias 1: the constant observable
    W = np.zeros((1, n))
    b = np.ones(1)
    meta = {"format": "hil-koopman", "version": 1, "model": kind, "state": state, "robot": robot.name, "nq": nq,
            "dt": dt, "lifted": N, "data_hash": "linearized:" + ",".join(f"{v:.6g}" for v in q0), "params": 0}
    return KoopmanModel(A, B, C, np.ones(n), [W], [b], meta)
