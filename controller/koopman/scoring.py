"""Open-loop prediction errors in coordinates common to momentum and explicit-state models.

The momentum model predicts x = [q, p], p = M(q) dq; NLK and NBK predict
x = [q, dq]. Velocity and momentum are a tangent and a cotangent vector at a
configuration; comparing a predicted one with the true one needs them at the
same configuration and a metric there. The arm has one of its own: the kinetic
energy, |v|^2_M(q) = v' M(q) v, and for a momentum error |dp|^2_M(q)^-1, which
is the same number as |M(q)^-1 dp|^2_M(q). So each model's velocity error is
measured in its own coordinate at the true q (momentum: |p_hat - p|_M(q)^-1,
explicit: |dq_hat - dq|_M(q)); converting either prediction to the other
coordinate with the true q gives exactly the same number. The position error is
counted once, in E_q.

Converting a prediction to the other coordinate at the model's own predicted
q_hat (dq_hat = M(q_hat)^-1 p_hat, or p_hat = M(q_hat) dq_hat) counts the
position error a second time, through M(q_hat) - M(q), and against whichever
model is converted; those forms are reported too ("... at q_hat"), as are
per-coordinate standardisations, which are not coordinate-free: in (q, dq) a
light distal link's velocity counts as much as the shoulder's.

Every score is sqrt((E_q + E_v) / 2) with
  E_q = mean over points and joints of ((q_hat_i - q_i) / sd(q_i))^2,
  E_v = the velocity part: mean over points of the squared kinetic norm divided
        by mean_train |dq|^2_M(q), or a mean of per-coordinate squares each
        divided by its training sd squared.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

METRICS = (
    "kinetic",  # headline: own velocity coordinate, kinetic norm at the true q
    "kinetic, dq at q_hat",
    "kinetic, p at q_hat",
    "std own coords",  # per-coordinate sd in each model's own state: (q, p) or (q, dq)
    "std (q,dq) at q_hat",
    "std (q,p) at q_hat",
    "q only",
)
DIVERGED = 1e6  # the per-coordinate error a non-finite or runaway prediction scores


@dataclass(frozen=True)
class Scales:
    """Training-set normalisers: per-joint sd of q, dq, p and mean |dq|^2_M(q)."""

    q: np.ndarray
    dq: np.ndarray
    p: np.ndarray
    ke: float

    @staticmethod
    def from_data(q: np.ndarray, dq: np.ndarray, M: np.ndarray) -> "Scales":
        p = np.einsum("tij,tj->ti", M, dq)
        return Scales(q.std(0), dq.std(0), p.std(0), float(np.mean(np.einsum("ti,tij,tj->t", dq, M, dq))))


def _quad(v: np.ndarray, M: np.ndarray) -> np.ndarray:
    return np.einsum("ti,tij,tj->t", v, M, v)


def _inv_quad(v: np.ndarray, M: np.ndarray) -> np.ndarray:
    return np.einsum("ti,ti->t", v, np.linalg.solve(M, v[..., None])[..., 0])


def squared_errors(state: str, x_hat: np.ndarray, q: np.ndarray, dq: np.ndarray, M: np.ndarray,
                   M_hat: np.ndarray, sc: Scales) -> dict[str, np.ndarray]:
    """Per-point squared error terms of predictions ``x_hat`` (T, 2n) of a model with state kind ``state``
    ("momentum" or "explicit") against the truth q, dq (T, n); M = M(q), M_hat = M(q_hat) (T, n, n).

    Returns {"q": (T, n) standardised position errors squared, and per metric name the (T,) velocity
    term}; rows of x_hat that are non-finite or beyond 1e6 score DIVERGED."""
    n = q.shape[1]
    with np.errstate(all="ignore"):
        ok = np.all(np.isfinite(x_hat), axis=1) & np.all(np.abs(x_hat) < 1e6, axis=1)
    truth_own = np.concatenate([q, np.einsum("tij,tj->ti", M, dq) if state == "momentum" else dq], axis=1)
    x = np.where(ok[:, None], x_hat, truth_own)  # diverged rows are overwritten below; this keeps solves finite
    q_hat, v_hat = x[:, :n], x[:, n:]
    p_true = truth_own[:, n:] if state == "momentum" else np.einsum("tij,tj->ti", M, dq)
    if state == "momentum":
        p_hat = v_hat
        own = _inv_quad(p_hat - p_true, M)
        own_std = ((p_hat - p_true) / sc.p) ** 2
        dq_at_hat = np.linalg.solve(M_hat, p_hat[..., None])[..., 0]
        p_at_hat = p_hat
    else:
        dq_hat = v_hat
        own = _quad(dq_hat - dq, M)
        own_std = ((dq_hat - dq) / sc.dq) ** 2
        dq_at_hat = dq_hat
        p_at_hat = np.einsum("tij,tj->ti", M_hat, dq_hat)
    big = DIVERGED ** 2
    bad = ~ok
    terms = {
        "q": np.where(bad[:, None], big, ((q_hat - q) / sc.q) ** 2),
        "kinetic": own / sc.ke,
        "kinetic, dq at q_hat": _quad(dq_at_hat - dq, M) / sc.ke,
        "kinetic, p at q_hat": _inv_quad(p_at_hat - p_true, M) / sc.ke,
        "std own coords": own_std.mean(1),
        "std (q,dq) at q_hat": (((dq_at_hat - dq) / sc.dq) ** 2).mean(1),
        "std (q,p) at q_hat": (((p_at_hat - p_true) / sc.p) ** 2).mean(1),
    }
    for k in METRICS[:-1]:
        terms[k] = np.where(bad, big, terms[k])
    return terms


def combine(terms: list[dict[str, np.ndarray]]) -> dict[str, float]:
    """RMS scores {metric: sqrt((E_q + E_v) / 2)} over every point of ``terms`` (a list of squared_errors)."""
    e_q = float(np.mean(np.concatenate([t["q"].ravel() for t in terms])))
    out = {m: float(np.sqrt((e_q + np.mean(np.concatenate([t[m] for t in terms]))) / 2)) for m in METRICS[:-1]}
    out["q only"] = float(np.sqrt(e_q))
    return out
