"""The saturation filter between a controller's torque and the arm: magnitude and rate limits.

RAL adds its observer's compensation to the MPC's output after the optimisation, so nothing in the
QP bounds the sum; the paper: "they must be appended to the MPC output, necessitating external
saturation filters for safety". This is that filter: per joint, the command is clipped to

    max(-tau_max, u_prev - rate dt) <= u <= min(tau_max, u_prev + rate dt)

u_prev being the last command it let through. The interval is never empty: u_prev itself lies
within +-tau_max. The first command has no predecessor and is clipped to +-tau_max only (the arm's
torque before the first command is not the controller's to know).
"""

from __future__ import annotations

import numpy as np


class SaturationFilter:
    def __init__(self, tau_max: np.ndarray, rate_max: np.ndarray | float | None, dt: float) -> None:
        self.tau_max = np.asarray(tau_max, float).copy()
        n = len(self.tau_max)
        self.step_max = None if rate_max is None else np.broadcast_to(np.asarray(rate_max, float) * dt, (n,)).copy()
        self.u_prev: np.ndarray | None = None
        self._lo = np.empty(n)
        self._hi = np.empty(n)
        self.clipped = 0  # how many commands the filter changed (a hint that compensation wanted more)

    def apply(self, u: np.ndarray) -> np.ndarray:
        """The command that goes out (a new array; ``u`` is left as it is)."""
        lo, hi = self._lo, self._hi
        np.negative(self.tau_max, out=lo)
        hi[:] = self.tau_max
        if self.u_prev is not None and self.step_max is not None:
            np.maximum(lo, self.u_prev - self.step_max, out=lo)
            np.minimum(hi, self.u_prev + self.step_max, out=hi)
        if not np.all(np.isfinite(u)):  # never pass NaN on: hold the last command there (zero before any)
            u = np.where(np.isfinite(u), u, 0.0 if self.u_prev is None else self.u_prev)
        out = np.clip(u, lo, hi)
        if not np.array_equal(out, u):
            self.clipped += 1
        self.u_prev = out
        return out

    def hold(self) -> np.ndarray | None:
        """The last command let through (None before the first)."""
        return self.u_prev
