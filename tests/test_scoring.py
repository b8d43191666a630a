"""The prediction score's common coordinates: one number whichever velocity coordinate a prediction is in."""

import numpy as np
import pytest

from controller.koopman.scoring import DIVERGED, METRICS, Scales, combine, squared_errors
from harness.model.dynamics import mass_matrix, pin_robot
from harness.model.robots import load_robot


@pytest.fixture(scope="module")
def arm():
    r = load_robot("serial_3r")
    pr = pin_robot(r)
    rng = np.random.default_rng(3)
    q = rng.uniform(r.q_min, r.q_max, size=(40, 3)) * 0.8
    dq = rng.normal(0, 1.0, size=(40, 3))
    M = np.stack([mass_matrix(pr, qi) for qi in q])
    return pr, q, dq, M, Scales.from_data(q, dq, M)


def _predict(arm, q_hat, dq_hat):
    pr, q, dq, M, sc = arm
    M_hat = np.stack([mass_matrix(pr, qi) for qi in q_hat])
    explicit = np.concatenate([q_hat, dq_hat], axis=1)
    # the same prediction expressed as a momentum-state prediction, converted at the true q
    momentum = np.concatenate([q_hat, np.einsum("tij,tj->ti", M, dq_hat)], axis=1)
    return (squared_errors("explicit", explicit, q, dq, M, M_hat, sc),
            squared_errors("momentum", momentum, q, dq, M, M_hat, sc))


def test_perfect_prediction_scores_zero(arm):
    _, q, dq, _, _ = arm
    for terms in _predict(arm, q, dq):
        assert all(v == pytest.approx(0.0, abs=1e-12) for v in combine([terms]).values())


def test_kinetic_score_does_not_depend_on_the_velocity_coordinate(arm):
    _, q, dq, _, _ = arm
    rng = np.random.default_rng(4)
    q_hat = q + rng.normal(0, 0.05, q.shape)
    dq_hat = dq + rng.normal(0, 0.3, dq.shape)
    e, m = (combine([t]) for t in _predict(arm, q_hat, dq_hat))
    assert e["kinetic"] > 0.05
    assert e["kinetic"] == pytest.approx(m["kinetic"], rel=1e-10)
    assert e["q only"] == pytest.approx(m["q only"], rel=1e-12)
    # the forms that convert at the predicted q do depend on it: that is why they are not the headline
    assert e["kinetic, dq at q_hat"] != pytest.approx(m["kinetic, dq at q_hat"], rel=1e-3)


def test_velocity_error_counts_in_the_kinetic_norm(arm):
    # the same dq error on the light distal joint costs less than on the heavy shoulder joint
    _, q, dq, _, _ = arm
    shoulder, distal = dq.copy(), dq.copy()
    shoulder[:, 0] += 0.2
    distal[:, 2] += 0.2
    es, ed = (combine([_predict(arm, q, v)[0]])["kinetic"] for v in (shoulder, distal))
    assert ed < es


def test_diverged_rows_score_large_not_nan(arm):
    _, q, dq, _, _ = arm
    q_hat = q.copy()
    q_hat[5, 1] = np.nan
    q_hat[7, 0] = 1e9
    for terms in _predict(arm, q_hat, dq):
        scores = combine([terms])
        assert set(scores) == set(METRICS)
        assert all(np.isfinite(v) and v > DIVERGED / 10 for v in scores.values())
