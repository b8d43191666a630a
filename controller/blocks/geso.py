"""Linear generalised extended state observer (GESO), one per state coordinate.

The paper's continuous observer

    x_hat' = C (A_c z + B_c u) + k1 (x - x_hat) + d_hat
    d_hat' = k2 (x - x_hat)

discretised by forward Euler over the control period, with the model's own
one-step increment standing in for dt C (A_c z + B_c u):

    x_hat+ = x_hat + [C (A z + B u) - x] + dt (k1 e + d_hat),   e = x - x_hat
    d_hat+ = d_hat + dt k2 e

With a constant per-step model error delta the error settles at e = 0 with
dt d_hat = delta, which is exactly the term the MPC adds to its prediction
(pinv(C) d_hat dt). Error dynamics: [[1 - dt k1, -1], [dt^2 k2, 1]] acting on
(e, dt d_hat); at 100 Hz with 40/800 the poles are 0.8 +- 0.2i, at 200 Hz with
100/2000 they are 0.86 and 0.64.
"""

from __future__ import annotations

import numpy as np


class Geso:
    def __init__(self, n: int, k1: float, k2: float, dt: float) -> None:
        self.k1, self.k2, self.dt = k1, k2, dt
        self.x_hat: np.ndarray | None = None
        self.d_hat = np.zeros(n)
        self._e = np.zeros(n)

    def correct(self, x: np.ndarray) -> np.ndarray:
        """Take the measurement x_k; returns d_hat_k (the estimate the MPC uses this step)."""
        if self.x_hat is None:
            self.x_hat = x.copy()
        np.subtract(x, self.x_hat, out=self._e)
        return self.d_hat

    def predict(self, x: np.ndarray, x_model_next: np.ndarray) -> None:
        """After u_k is chosen: x_model_next = C (A z_k + B u_k) from the measured z_k."""
        e = self._e
        self.x_hat += (x_model_next - x) + self.dt * (self.k1 * e + self.d_hat)
        self.d_hat += self.dt * self.k2 * e
