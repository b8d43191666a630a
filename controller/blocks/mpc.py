"""Linear MPC on a lifted linear model, condensed and solved with PIQP.

    min  sum_{k=1..S} |C z_k - x_ref_k|^2_Q + sum_{k=0..S-1} |u_k|^2_R
    s.t. z_{k+1} = A z_k + B u_k + e,   z_0 = lift(x_0),   e = pinv(C) d_hat dt
         u_min <= u_k <= u_max,   q_min - s <= (C z_k)_q <= q_max + s,  s >= 0 (every limit_stride-th k)

plus an exact penalty on the slack s (soft joint limits) and, optionally, |u_k - u_{k-1}|^2.
With ``offsets=True`` the prediction also takes a known per-step term in x coordinates,
z_{k+1} = ... + pinv(C) r_k (KGP's GP mean along the horizon, controller.kgp): X gains Xi R.

The states are eliminated (X = Phi z0 + Psi e + Gamma U), so the QP has only the
inputs as variables and its Hessian does not depend on the state: everything
but the linear cost and the constraint bounds is built once per model, and a
step only updates c, h_l and h_u. Move blocking (``blocks``) holds an input
over several steps, which shrinks the QP where the horizon must stay long.

Since the Hessian is fixed, its inverse is too: each step first takes the unconstrained minimiser
U* = -P^-1 c. When U* keeps every torque bound and every joint bound (no slack), it is the QP's
optimum exactly (KKT with every multiplier of a bound zero and the slacks at zero, where their
positive linear cost holds them), and PIQP is not called; otherwise PIQP solves the QP as before.
Tracking away from the limits is the common case: one matrix-vector product instead of an
interior-point solve (``MpcResult.piqp`` says which one answered).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import piqp


@dataclass
class MpcResult:
    plan: np.ndarray  # (S, m) inputs over the horizon
    status: str  # "solved", or why the fallback was used
    solve_time_s: float  # the whole solve(): free response, cost and bound updates, the solver
    ok: bool
    piqp: bool = True  # False: the unconstrained minimiser kept every bound and is the optimum (no solver call)


def _blocking(S: int, blocks: list[int] | None) -> np.ndarray:
    """(S, nb) 0/1 matrix: step k uses block j's input."""
    blocks = blocks or [1] * S
    if sum(blocks) != S or min(blocks) < 1:
        raise ValueError(f"blocks {blocks} must be positive and sum to the horizon {S}")
    T = np.zeros((S, len(blocks)))
    k = 0
    for j, b in enumerate(blocks):
        T[k:k + b, j] = 1.0
        k += b
    return T


def _predictions(A: np.ndarray, B: np.ndarray, C: np.ndarray, S: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Phi (S n, N), Psi (S n, N), Gamma (S n, S m) of the condensed prediction X = Phi z0 + Psi e + Gamma U."""
    N, m = B.shape
    n = C.shape[0]
    Ak = [np.eye(N)]  # powers of A, once
    for _ in range(S):
        Ak.append(A @ Ak[-1])
    CA = [C @ a for a in Ak]  # C A^k
    Phi = np.vstack([CA[k] for k in range(1, S + 1)])
    Psi = np.vstack([sum(CA[i] for i in range(k)) for k in range(1, S + 1)])
    Gam = np.zeros((S * n, S * m))
    CAB = [c @ B for c in CA]
    for k in range(1, S + 1):
        for j in range(k):
            Gam[(k - 1) * n:k * n, j * m:(j + 1) * m] = CAB[k - 1 - j]
    return Phi, Psi, Gam


def _offset_response(A: np.ndarray, C: np.ndarray, S: int) -> np.ndarray:
    """Xi (S n, S n): outputs X_1..X_S from per-step offsets r_0..r_{S-1} entering as z+ = ... + pinv(C) r."""
    n, N = C.shape
    E = np.linalg.pinv(C)  # [I; 0] for C = [I, 0]
    blocks = [C @ E]
    Ak = np.eye(N)
    for _ in range(S - 1):
        Ak = A @ Ak
        blocks.append(C @ Ak @ E)  # C A^i pinv(C)
    Xi = np.zeros((S * n, S * n))
    for k in range(1, S + 1):
        for j in range(k):
            Xi[(k - 1) * n:k * n, j * n:(j + 1) * n] = blocks[k - 1 - j]
    return Xi


def _rate_penalty(T: np.ndarray, du_weight: np.ndarray, S: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """|u_k - u_{k-1}|^2_W over the blocked inputs, u_{-1} the input in force: (its Hessian, the linear term's
    factor on u_{-1}). It damps the fast modes a learned model gets wrong (without it a step disturbance
    can set off chatter at the Nyquist rate)."""
    D = np.eye(S * m) - np.eye(S * m, k=-m)
    Wbar = np.tile(np.asarray(du_weight, float), S)
    DT = D @ T
    return DT.T @ (Wbar[:, None] * DT), -(DT.T[:, :m] * Wbar[:m])


class LinearMpc:
    def __init__(self, A: np.ndarray, B: np.ndarray, C: np.ndarray, *, horizon: int, q_weight: np.ndarray,
                 r_weight: np.ndarray, u_min: np.ndarray, u_max: np.ndarray, q_min: np.ndarray | None = None,
                 q_max: np.ndarray | None = None, blocks: list[int] | None = None, eps: float = 1e-6,
                 max_iter: int = 50, limit_stride: int = 1, du_weight: np.ndarray | None = None,
                 offsets: bool = False) -> None:
        N, m = B.shape
        n = C.shape[0]
        S = horizon
        self.S, self.m, self.n, self.N = S, m, n, N
        self.Phi, self.Psi, Gam = _predictions(A, B, C, S)
        T = np.kron(_blocking(S, blocks), np.eye(m))  # (S m, nb m)
        self.T = T
        G = Gam @ T
        self._G = G  # predicted outputs = free response + G @ input variables
        self._Xi = _offset_response(A, C, S) if offsets else None
        Qbar = np.tile(np.asarray(q_weight, float), S)
        Rbar = np.tile(np.asarray(r_weight, float), S)
        self._GtQ = G.T * Qbar  # (nv, S n)
        self._TtR = T.T * Rbar  # (nv, S m): the linear cost of a torque reference
        P = self._GtQ @ G + T.T @ (Rbar[:, None] * T)
        self._du_lin = None
        if du_weight is not None and np.any(np.asarray(du_weight) > 0):
            P_du, self._du_lin = _rate_penalty(T, du_weight, S, m)
            P = P + P_du
        P = 0.5 * (P + P.T)
        self._P_inv_neg = -np.linalg.inv(P)  # the unconstrained minimiser is -P^-1 c
        self._u_star = np.zeros(P.shape[0])
        nv = T.shape[1]
        self.nv = nv
        self._nb = len(blocks or [1] * S)
        self.u_min = np.asarray(u_min, float)
        self.u_max = np.asarray(u_max, float)
        x_l = np.tile(self.u_min, self._nb)
        x_u = np.tile(self.u_max, self._nb)
        self._qrows = None
        Gmat = hl = hu = None
        self.ns = 0
        Pfull, cs = P, np.zeros(0)
        if q_min is not None and q_max is not None:
            Gmat, hl, hu, Pfull, cs = self._soft_joint_limits(G, P, q_min, q_max, q_weight, limit_stride)
            x_l = np.r_[x_l, np.zeros(self.ns)]
            x_u = np.r_[x_u, np.full(self.ns, np.inf)]
        self._c = np.zeros(nv + self.ns)
        self._c[nv:] = cs
        self._x_lo, self._x_hi = x_l[:nv].copy(), x_u[:nv].copy()
        self.solver = _dense_solver(eps, max_iter)
        self.solver.setup(np.asfortranarray(Pfull), self._c.copy(), None, None, Gmat, hl, hu, x_l, x_u)
        self._free = np.zeros(S * n)
        self._prev: np.ndarray | None = None
        self.last_solution: np.ndarray | None = None  # the QP's x (inputs, then slacks) of the last solve
        self.unconstrained_first = True  # False: PIQP answers every step (bench/control_step.py's comparison)

    def _soft_joint_limits(self, G, P, q_min, q_max, q_weight, limit_stride: int):
        """Joint-position bounds on the predicted q every ``limit_stride`` steps (and at the horizon's end).

        Limits are approached slowly, and each bounded step costs the solver nq more rows. They are soft:
        one slack per bounded row, with an exact (L1) penalty, so a model that predicts a violation no
        allowed torque can avoid makes the plan pay for it instead of making the QP infeasible.
        Returns the constraint matrix, its bounds, the Hessian with the slacks and the slacks' linear cost.
        """
        S, n, nv = self.S, self.n, self.nv
        nq = len(q_min)
        steps = sorted(set(range(limit_stride - 1, S, limit_stride)) | {S - 1})
        rows = np.concatenate([np.arange(nq) + k * n for k in steps])
        self._qrows = rows
        Gq = G[rows]
        self.Gamma_q = Gq  # predicted q = free_q + Gamma_q @ input variables
        ns = self.ns = len(rows)
        I = np.eye(ns)
        # q + s >= q_lo  and  q - s <= q_hi, with s >= 0
        Gmat = np.asfortranarray(np.block([[Gq, I], [Gq, -I]]))
        self._q_lo = np.tile(np.asarray(q_min, float), len(steps))
        self._q_hi = np.tile(np.asarray(q_max, float), len(steps))
        self._inf = np.full(ns, np.inf)
        hl = np.r_[self._q_lo, -self._inf]
        hu = np.r_[self._inf, self._q_hi]
        self._hl, self._hu = hl.copy(), hu.copy()  # per-step bounds, filled in place
        scale = max(float(np.max(q_weight)), 1.0)
        Pfull = np.block([[P, np.zeros((nv, ns))], [np.zeros((ns, nv)), 1e2 * scale * np.eye(ns)]])
        return Gmat, hl, hu, Pfull, np.full(ns, 1e3 * scale)

    def free_response(self, z0: np.ndarray, e: np.ndarray, r: np.ndarray | None = None) -> np.ndarray:
        """Predicted outputs X_1..X_S with zero input: Phi z0 + Psi e (+ Xi r), shape (S n,)."""
        np.dot(self.Phi, z0, out=self._free)
        self._free += self.Psi @ e
        if r is not None:
            if self._Xi is None:
                raise ValueError("per-step offsets need LinearMpc(..., offsets=True)")
            self._free += self._Xi @ r.reshape(-1)
        return self._free

    def predicted_outputs(self) -> np.ndarray | None:
        """X_1..X_S (S, n) of the last solved plan (free response + G U), None after a fallback."""
        if self.last_solution is None:
            return None
        return (self._free + self._G @ self.last_solution[: self.nv]).reshape(self.S, self.n)

    def solve(self, z0: np.ndarray, e: np.ndarray, x_ref: np.ndarray, u_prev: np.ndarray | None = None,
              u_ref: np.ndarray | None = None, r: np.ndarray | None = None) -> MpcResult:
        """x_ref (S, n): the reference for steps 1..S; u_prev: the input in force (for the rate penalty);
        u_ref (S, m): the torques the input cost is measured from (default zero: r |u|^2);
        r (S, n): per-step offsets in x coordinates (needs offsets=True)."""
        t0 = time.perf_counter()
        self.last_solution = None
        free = self.free_response(z0, e, r)
        c = self._GtQ @ (free - x_ref.reshape(-1))
        if u_ref is not None:
            c -= self._TtR @ u_ref.reshape(-1)
        if self._du_lin is not None and u_prev is not None:
            c += self._du_lin @ u_prev
        if not np.isfinite(c).all():  # (the array's methods: np.all's wrapper costs more than the test here)
            # a NaN state or reference would poison the solver's factorisation: never hand it over
            return MpcResult(self.fallback(), "non-finite data", time.perf_counter() - t0, False)
        u = np.dot(self._P_inv_neg, c, out=self._u_star)
        fq = free[self._qrows] if self._qrows is not None else None
        if self.unconstrained_first and self._inside(u, fq):
            self.last_solution = np.zeros(self.nv + self.ns)
            self.last_solution[: self.nv] = u
            return self._solved(time.perf_counter() - t0, by_piqp=False)
        self._c[: self.nv] = c
        if fq is not None:
            np.subtract(self._q_lo, fq, out=self._hl[: self.ns])
            np.subtract(self._q_hi, fq, out=self._hu[self.ns:])
            self.solver.update(c=self._c, h_l=self._hl, h_u=self._hu)
        else:
            self.solver.update(c=self._c)
        status = self.solver.solve()
        dt = time.perf_counter() - t0
        if status == piqp.PIQP_SOLVED and np.all(np.isfinite(self.solver.result.x[: self.nv])):
            self.last_solution = self.solver.result.x.copy()
            return self._solved(dt, by_piqp=True)
        return MpcResult(self.fallback(), str(status).rsplit(".", 1)[-1], dt, False)

    def _inside(self, u: np.ndarray, fq: np.ndarray | None) -> bool:
        """Whether the inputs ``u`` keep every torque bound and, with the free response's joint positions
        ``fq``, every joint bound without slack: then the unconstrained minimiser is the QP's optimum."""
        if not ((u >= self._x_lo).all() and (u <= self._x_hi).all()):
            return False
        if fq is None:
            return True
        q = fq + self.Gamma_q @ u
        return bool((q >= self._q_lo).all() and (q <= self._q_hi).all())

    def _solved(self, dt: float, by_piqp: bool) -> MpcResult:
        """The plan of ``last_solution``'s inputs."""
        plan = (self.T @ self.last_solution[: self.nv]).reshape(self.S, self.m)
        # solver tolerance may leave eps outside: clipped (np.clip's arithmetic, without its wrapper's cost)
        np.maximum(plan, self.u_min, out=plan)
        np.minimum(plan, self.u_max, out=plan)
        self._prev = plan
        return MpcResult(plan, "solved", dt, True, by_piqp)

    def fallback(self) -> np.ndarray:
        """The previous plan shifted by one step (its last input repeated), clamped; zeros clamped if none."""
        if self._prev is None:
            plan = np.zeros((self.S, self.m))
        else:
            plan = np.vstack([self._prev[1:], self._prev[-1:]])
        plan = np.clip(np.nan_to_num(plan), self.u_min, self.u_max)
        self._prev = plan
        return plan


def _dense_solver(eps: float, max_iter: int) -> "piqp.DenseSolver":
    solver = piqp.DenseSolver()
    s = solver.settings
    s.num_threads = 1  # the plant and the recorder need the other core
    s.preconditioner_reuse_on_update = True  # P and G never change, only c and the bounds
    s.eps_abs = eps
    s.eps_rel = eps
    s.max_iter = max_iter
    s.verbose = False
    s.compute_timings = False
    return solver
