"""Higher-order nonlinear extended state observer (Han's ESO with the fal gain), one per joint.

The RAL baseline's observer (docs/baselines.md, "## RAL"). Each joint is seen as

    q'' = a_known + f

where ``a_known`` is what the controller's model predicts for the applied torque and ``f`` the lumped
rest (external torque, model error, actuator faults), in rad/s^2. With ``extended`` = r - 2 extra
states the observer of order r = 2 + extended estimates z = [q, q', f, f', ...] from q alone (Han's
ESO measures the output only), correcting every state with a nonlinear function of e = z_1 - q:

    z_1' = z_2 - b_1 fal(e, a_1, delta)
    z_2' = z_3 - b_2 fal(e, a_2, delta) + a_known
    z_i' = z_{i+1} - b_i fal(e, a_i, delta)          (3 <= i < r)
    z_r' =         - b_r fal(e, a_r, delta)

    fal(e, a, delta) = |e|^a sign(e)        for |e| > delta
                       e / delta^(1 - a)     for |e| <= delta

with Han's exponents a_i = 2^-(i-1) (1, 1/2, 1/4, ...). The gains are chosen so that the observer
linearised about e = 0 (the |e| <= delta branch) has all r poles at -omega (Gao's bandwidth
parameterisation): b_i = binom(r, i) omega^i delta^(1 - a_i). Beyond delta the correction grows only
as |e|^a_i: less peaking on a large error than the linear observer of the same bandwidth, and a high
incremental gain near zero (the chattering the paper attributes to RAL, "when paired with a high-gain
base controller"). With two extended states (order 4) a ramp in f is tracked without lag; order 3 (one
extended state) leaves a lag proportional to its slope.

Discretised by forward Euler over the control period (as controller/blocks/geso.py is), with the model's own
velocity increment over the step standing in for dt a_known. The linear part's discrete poles are
then 1 - omega dt (0.7 at 100 Hz with omega = 30).
"""

from __future__ import annotations

from math import comb

import numpy as np


def fal(e: np.ndarray, alpha: float, delta: float, out: np.ndarray | None = None) -> np.ndarray:
    """Han's fal: |e|^alpha sign(e) outside +-delta, the line through 0 meeting it at +-delta inside."""
    a = np.abs(e)
    out = np.multiply(np.power(np.maximum(a, delta), alpha - 1.0), e, out=out)
    # |e| > delta: |e|^(alpha-1) e = |e|^alpha sign(e); |e| <= delta: delta^(alpha-1) e
    return out


class NonlinearEso:
    """One observer of order 2 + ``extended`` per joint, all joints in one array (rows: z_1 .. z_r)."""

    def __init__(self, n: int, omega: float, dt: float, *, extended: int = 2, delta: float = 0.01) -> None:
        if extended < 1 or omega <= 0 or dt <= 0 or delta <= 0:
            raise ValueError("need extended >= 1, omega > 0, dt > 0 and delta > 0")
        r = 2 + extended
        self.r, self.n, self.dt, self.delta = r, n, dt, delta
        self.alphas = np.array([2.0 ** -i for i in range(r)])  # 1, 1/2, 1/4, ...
        self.betas = np.array([comb(r, i + 1) * omega ** (i + 1) * delta ** (1.0 - self.alphas[i]) for i in range(r)])
        self.z = np.zeros((r, n))
        self._started = False
        self._e = np.zeros(n)
        self._g = np.zeros(n)

    @property
    def f_hat(self) -> np.ndarray:
        """The estimated lumped acceleration f, rad/s^2 (a view: copy it to keep it)."""
        return self.z[2]

    def correct(self, q: np.ndarray, dq: np.ndarray | None = None) -> np.ndarray:
        """Take the measured q_k (dq only seeds the velocity estimate on the first call); returns f_hat_k."""
        if not self._started:
            self.z[0] = q
            if dq is not None:
                self.z[1] = dq
            self._started = True
        np.subtract(self.z[0], q, out=self._e)
        return self.z[2]

    def predict(self, dv_known: np.ndarray) -> None:
        """After the torque of step k is applied: dv_known = the model's velocity increment over the step."""
        z, e, g, dt = self.z, self._e, self._g, self.dt
        r = self.r
        # Euler over one period, every right-hand side from the values at k (z[i + 1] is read before it moves)
        for i in range(r):
            fal(e, self.alphas[i], self.delta, out=g)
            g *= self.betas[i]
            if i + 1 < r:
                z[i] += dt * (z[i + 1] - g)
            else:
                z[i] -= dt * g
            if i == 1:
                z[i] += dv_known
