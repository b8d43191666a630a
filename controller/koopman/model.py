"""Koopman models at run time: numpy only (this module must never import torch).

A model file (``.npz``) holds, in physical units:

- ``A`` (N, N), ``B`` (N, m) for linear models or (N, (N+1)*m) for the bilinear NBK,
  ``C`` (n, N) = [I_n, 0]: ``z+ = A z + B u`` (linear) or ``z+ = A z + B kron([z; 1], u)``
  (the constant observable gives the bilinear model a plain linear input term too; without
  it NBK could not represent even NLK's B u, which made it a weaker baseline than it is),
  ``x = C z``. For the momentum model ``B = [0; I*dt; 0]`` exactly, as in the paper.
- the encoder: ``lift(x) = [x, phi(x / x_scale)]``, phi an MLP (``enc_W{i}``,
  ``enc_b{i}``, tanh between layers, linear last layer); ``x_scale`` is the
  training set's per-coordinate std, so the network sees numbers of order one
  while A, B and C act on physical x (rad, Nm s or rad/s) and u (Nm).
- ``meta``: JSON with format/version, model (momentum|nlk|nbk), state
  (momentum: x = [q, M(q) dq]; explicit: x = [q, dq]), robot, nq, dt, lifted
  size, data hash, training record, parameter count, train/val/test split,
  and ``gain`` (momentum only; absent means constant): "constant", the
  paper's A as it is, or "scheduled", whose q rows are the state's own
  kinematics at the pose, q+ = q + dt M(q)^-1 p (``KoopmanModel.at_pose``):
  on an arm whose inertia changes severalfold with the pose no constant
  q <- p block is near dt M(q)^-1 everywhere, and an MPC planning with it
  over- or under-drives a joint; the passive rows (p, phi) stay learned.

Why physical units in the file: the MPC and the GESO use A, B, C as the
paper writes them and need not know how training normalised anything.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harness.contract.errors import ModelError

FORMAT = "hil-koopman"
VERSION = 1
MODELS = {"momentum": "momentum", "nlk": "explicit", "nbk": "explicit"}  # model -> state kind
GAINS = ("constant", "scheduled")  # the momentum model's q <- p block: as learned, or dt M(q)^-1 at the pose


class ModelFileError(ModelError):
    """A model file that cannot be used, with the file and the reason."""


@dataclass
class KoopmanModel:
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    x_scale: np.ndarray
    weights: list[np.ndarray]  # W0, W1, ... each (out, in)
    biases: list[np.ndarray]
    meta: dict = field(default_factory=dict)

    # -- what the file says
    @property
    def kind(self) -> str:
        return self.meta["model"]

    @property
    def state(self) -> str:
        return self.meta["state"]

    @property
    def bilinear(self) -> bool:
        return self.kind == "nbk"

    @property
    def gain(self) -> str:
        return self.meta.get("gain", "constant")

    @property
    def scheduled(self) -> bool:
        return self.gain == "scheduled"

    @property
    def robot(self) -> str:
        return self.meta["robot"]

    @property
    def dt(self) -> float:
        return float(self.meta["dt"])

    @property
    def n(self) -> int:
        return self.C.shape[0]

    @property
    def N(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.n // 2

    # -- the model
    def lift(self, x: np.ndarray) -> np.ndarray:
        """z = [x, phi(x / x_scale)] for x of shape (n,) or (batch, n)."""
        x = np.asarray(x, dtype=np.float64)
        h = x / self.x_scale
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = h @ w.T + b
            if i < last:
                h = np.tanh(h)
        return np.concatenate([x, h], axis=-1)

    def at_pose(self, m_inv: np.ndarray) -> np.ndarray:
        """A at a pose whose M(q)^-1 is ``m_inv``: a scheduled model's q rows are q+ = q + dt M(q)^-1 p
        (its learned q rows left out); a constant model's A is the same at every pose."""
        if not self.scheduled:
            return self.A
        A = self.A.copy()
        m = self.m
        A[:m] = 0.0
        A[:m, :m] = np.eye(m)
        A[:m, m:2 * m] = self.dt * m_inv
        return A

    def step(self, z: np.ndarray, u: np.ndarray, m_inv: np.ndarray | None = None) -> np.ndarray:
        """One step z+ for z (N,) or (batch, N) and u (m,) or (batch, m); a scheduled model needs M(q)^-1
        at each z's pose, ``m_inv`` (m, m) or (batch, m, m)."""
        z = np.asarray(z, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        if self.bilinear:
            z1 = np.concatenate([z, np.ones(z.shape[:-1] + (1,))], axis=-1)
            zu = (z1[..., :, None] * u[..., None, :]).reshape(*z.shape[:-1], -1)  # kron([z; 1], u) row by row
            return z @ self.A.T + zu @ self.B.T
        out = z @ self.A.T + u @ self.B.T
        if self.scheduled:
            if m_inv is None:
                raise ValueError("a scheduled model steps with M(q)^-1 at the pose (m_inv)")
            m = self.m
            out[..., :m] = z[..., :m] + self.dt * np.einsum("...ij,...j->...i", m_inv, z[..., m:2 * m])
        return out

    def with_gain(self, gain: str, **meta) -> "KoopmanModel":
        """The same learned model with its q <- p block ``gain`` ("constant" or "scheduled"); ``meta`` is
        added to its record (why the variant was chosen)."""
        if gain not in GAINS:
            raise ValueError(f"gain {gain!r}: expected one of {', '.join(GAINS)}")
        if gain == "scheduled" and self.state != "momentum":
            raise ValueError(f"a scheduled gain is the momentum state's kinematics; a {self.kind} model has none")
        return KoopmanModel(self.A, self.B, self.C, self.x_scale, self.weights, self.biases,
                            {**self.meta, "gain": gain, **meta})

    def rollout(self, x0: np.ndarray, u: np.ndarray, m_inv=None) -> np.ndarray:
        """Open-loop prediction in the lifted space: x_0..x_H (H+1, n) or (H+1, batch, n) for u (H, [batch,] m);
        a scheduled model needs ``m_inv(q)``, M(q)^-1 of a pose (m,) or of poses (batch, m)."""
        z = self.lift(x0)
        out = [z @ self.C.T]
        for k in range(u.shape[0]):
            z = self.step(z, u[k], m_inv(z[..., :self.m]) if self.scheduled and m_inv is not None else None)
            out.append(z @ self.C.T)
        return np.stack(out)

    def param_count(self) -> int:
        return int(self.meta.get("params", 0))


def save_model(model: KoopmanModel, path: str | Path) -> None:
    arrays = {"A": model.A, "B": model.B, "C": model.C, "x_scale": model.x_scale}
    for i, (w, b) in enumerate(zip(model.weights, model.biases)):
        arrays[f"enc_W{i}"] = w
        arrays[f"enc_b{i}"] = b
    meta = {"format": FORMAT, "version": VERSION, "layers": len(model.weights), **model.meta}
    np.savez(Path(path), meta=np.array(json.dumps(meta)), **{k: np.asarray(v, np.float64) for k, v in arrays.items()})


def load_model(path: str | Path, robot: str | None = None, dt: float | None = None) -> KoopmanModel:
    """Read and check a model file; ``robot``/``dt`` given means the caller needs exactly those."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except FileNotFoundError:
        raise ModelFileError(f"{path}: no such model file") from None
    except (zipfile.BadZipFile, EOFError, ValueError, OSError) as exc:
        raise ModelFileError(f"{path}: truncated or not a model file ({type(exc).__name__}: {exc}); "
                             "train it again with hil train") from None
    if "meta" not in data:
        raise ModelFileError(f"{path}: no 'meta' record: not a {FORMAT} model file")
    try:
        meta = json.loads(str(data["meta"]))
    except json.JSONDecodeError as exc:
        raise ModelFileError(f"{path}: unreadable meta record: {exc}") from None
    if meta.get("format") != FORMAT:
        raise ModelFileError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    if meta.get("version") != VERSION:
        raise ModelFileError(f"{path}: format version {meta.get('version')}, this code reads version {VERSION}")
    for key in ("model", "state", "robot", "nq", "dt", "layers"):
        if key not in meta:
            raise ModelFileError(f"{path}: meta has no {key!r}")
    if meta["model"] not in MODELS or MODELS[meta["model"]] != meta["state"]:
        raise ModelFileError(f"{path}: model {meta['model']!r} with state {meta['state']!r} is not a known pairing")
    if meta.get("gain", "constant") not in GAINS or (meta.get("gain") == "scheduled" and meta["state"] != "momentum"):
        raise ModelFileError(f"{path}: gain {meta.get('gain')!r} with state {meta['state']!r}: expected "
                             f"{' or '.join(GAINS)}, scheduled for the momentum state only")
    layers = int(meta["layers"])
    need = ["A", "B", "C", "x_scale", *(f"enc_{p}{i}" for i in range(layers) for p in "Wb")]
    missing = [k for k in need if k not in data]
    if missing:
        raise ModelFileError(f"{path}: missing arrays {missing}")
    model = KoopmanModel(data["A"], data["B"], data["C"], data["x_scale"],
                         [data[f"enc_W{i}"] for i in range(layers)], [data[f"enc_b{i}"] for i in range(layers)], meta)
    _check_shapes(model, path)
    if robot is not None and model.robot != robot:
        raise ModelFileError(f"{path}: trained for robot {model.robot!r}, but this run's robot is {robot!r}")
    if dt is not None and abs(model.dt - dt) > 1e-12:
        raise ModelFileError(f"{path}: trained at dt = {model.dt:g} s ({1 / model.dt:g} Hz), but this run's control "
                             f"period is {dt:g} s ({1 / dt:g} Hz); a discrete-time model only holds at its own dt")
    return model


def _check_shapes(m: KoopmanModel, path: Path) -> None:
    n = 2 * int(m.meta["nq"])
    N = m.A.shape[0] if m.A.ndim == 2 else -1
    P = N - n
    problems = []
    if m.A.shape != (N, N) or P < 0:
        problems.append(f"A is {m.A.shape}, expected square N x N with N >= {n}")
    if m.C.shape != (n, N):
        problems.append(f"C is {m.C.shape}, expected ({n}, {N})")
    want_b = (N, (N + 1) * (n // 2)) if m.bilinear else (N, n // 2)
    if m.B.shape != want_b:
        old = " (an NBK file from before the constant observable was added: retrain it)" if m.bilinear and m.B.shape == (N, N * (n // 2)) else ""
        problems.append(f"B is {m.B.shape}, expected {want_b}{old}")
    if m.x_scale.shape != (n,) or np.any(m.x_scale <= 0):
        problems.append(f"x_scale must be {n} positive values, got shape {m.x_scale.shape}")
    prev = n
    for i, (w, b) in enumerate(zip(m.weights, m.biases)):
        if w.ndim != 2 or w.shape[1] != prev or b.shape != (w.shape[0],):
            problems.append(f"encoder layer {i}: W {w.shape}, b {b.shape} do not follow from input size {prev}")
            break
        prev = w.shape[0]
    if prev != P:
        problems.append(f"encoder gives {prev} observables, A needs P = {P}")
    if any(not np.all(np.isfinite(a)) for a in (m.A, m.B, m.C, m.x_scale, *m.weights, *m.biases)):
        problems.append("non-finite values")
    if problems:
        raise ModelFileError(f"{path}: inconsistent model: " + "; ".join(problems))


# ---------------------------------------------------------------- state coordinates


def to_state(kind: str, q: np.ndarray, dq: np.ndarray, pr=None) -> np.ndarray:
    """x from joint positions and velocities (T, nq): [q, dq], or [q, M(q) dq] for the momentum state."""
    q, dq = np.atleast_2d(q), np.atleast_2d(dq)
    if kind == "explicit":
        return np.concatenate([q, dq], axis=1)
    from harness.model.dynamics import mass_matrix

    p = np.stack([mass_matrix(pr, qi) @ vi for qi, vi in zip(q, dq)])
    return np.concatenate([q, p], axis=1)


def to_q_dq(kind: str, x: np.ndarray, pr=None) -> tuple[np.ndarray, np.ndarray]:
    """(q, dq) from states (T, n); the momentum state's p goes back through M(q)^-1 at the state's own q."""
    x = np.atleast_2d(x)
    n = x.shape[1] // 2
    q = x[:, :n]
    if kind == "explicit":
        return q, x[:, n:]
    from harness.model.dynamics import mass_matrix

    return q, np.stack([np.linalg.solve(mass_matrix(pr, qi), pi) for qi, pi in zip(q, x[:, n:])])
