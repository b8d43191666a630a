"""Training Koopman models with torch (training only; run time is controller.koopman.model, numpy).

All three models share the encoder family (MLP n -> hidden -> hidden -> P,
tanh), the lifted size, the optimiser (Adam), the loss and the epoch budget;
they differ only in the state (momentum [q, M dq] vs explicit [q, dq]) and the
input term (known B, learned B, learned bilinear B over kron([z; 1], u)). Everything is float64:
the numpy/torch agreement test asks for 1e-9, and the nets are small enough
that the cost does not matter on a CPU.

Loss over windows of ``horizon`` steps rolled out in the lifted space
(z_hat_{k+1} = A z_hat_k + B u_k from z_hat_0 = lift(x_0)):
  a1 * mean |x_{k+1} - C z_hat_{k+1}|^2 + a2 * mean |lift(x_{k+1}) - z_hat_{k+1}|^2
  + g1 |W|_1 + g2 |W|_2^2 over the encoder weights,
in normalised coordinates (x / x_scale, u / u_scale). Squared errors (the
paper writes norms): same minimiser family, smoother gradients.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch import nn

from controller.koopman.dataset import Dataset, Trajectory, load_folder, split_by_trajectory
from controller.koopman.model import MODELS, KoopmanModel, save_model, to_state
from harness.contract.robot_file import robot_label

DTYPE = torch.float64


@dataclass
class TrainConfig:
    epochs: int = 200
    lifted: int = 32  # P
    hidden: int = 64
    horizon: int = 10
    batch: int = 64  # 256 gave too few updates per epoch (see bench/prediction.py's docstring)
    lr: float = 1e-3
    a1: float = 1.0
    a2: float = 1.0
    g1: float = 1e-7
    g2: float = 1e-6
    patience: int = 20
    seed: int = 0
    threads: int = 1
    # Per-coordinate weights of the state errors in the loss. "state": every coordinate divided by its
    # std (the original loss). "delta": additionally weighted by (std x_i / std dx_i)^2, dx_i the per-step
    # change, i.e. errors measured against how much a coordinate moves in one step (normalised to mean 1).
    # At 200 Hz q moves ~0.5 % of its std per step: under "state" a q prediction that just holds q costs
    # almost nothing, so the encoder never learns the M(q)^-1 p features the q rows need.
    # The defaults are the settings that work on a new arm as they are (the FR3's, found by hand; bench/new_arm.md
    # runs them on every fixed-base arm of example-robot-data): delta weighting, cosine decay, least squares
    # before training and the gain prior. The original paper-style loss is loss_weight "state", lr_min
    # None, lstsq "none", gain_prior "none" (the committed 3R models and bench/prediction.py use it).
    loss_weight: str = "delta"
    lr_min: float | None = 1e-5  # cosine decay of the learning rate from lr to lr_min over `epochs` (None: constant)
    # least squares for A (and B for NLK/NBK) given the encoder, one-step in the lifted space (EDMD):
    # "init" before the first epoch, "final" after training (kept only if validation improves), or both
    lstsq: str = "init"
    # "mean-inertia": after training, the input-to-motion gain block is set to dt * E[M(q)^-1] over the
    # training states (momentum: A's q <- p block, q+ = q + dt M^-1 p; NLK: B's dq rows,
    # dq+ = dq + dt M^-1 u; not for NBK); a following lstsq "final" refits the other entries around it.
    # Why: on an arm whose mass matrix is badly conditioned (the simulated FR3 has no rotor inertia:
    # cond M ~ 2e4, joint 7 ~ 1e-4 kg m^2) p7 and u7 are mostly coupling terms that cancel, and the
    # prediction-optimal constant gain is attenuated ~100x; an MPC with that gain over-drives the wrist.
    # Holding the block fixed *during* training does not help: the rest of A learns to cancel its effect
    # within a few steps. "none": everything learned (the original models). "auto": mean-inertia where it
    # applies (momentum, NLK), none for NBK.
    gain_prior: str = "auto"

    def prior_for(self, kind: str) -> str:
        return ("none" if kind == "nbk" else "mean-inertia") if self.gain_prior == "auto" else self.gain_prior


@dataclass
class TrainResult:
    model: KoopmanModel
    history: list[dict] = field(default_factory=list)
    best_val: float = float("inf")
    best_epoch: int = 0
    seconds: float = 0.0
    params: int = 0
    net: "KoopmanNet | None" = None  # the trained torch module (best epoch), for tests and inspection
    test: Dataset | None = None  # the held-out trajectories (train_from_folder): the fitness report's data


class KoopmanNet(nn.Module):
    """The model in normalised coordinates: z = [x/sx, phi(x/sx)], u/su."""

    def __init__(self, kind: str, n: int, cfg: TrainConfig, x_scale: np.ndarray, u_scale: np.ndarray, dt: float) -> None:
        super().__init__()
        self.kind, self.n, self.m, self.P = kind, n, n // 2, cfg.lifted
        N = n + cfg.lifted
        self.N = N
        self.register_buffer("x_scale", torch.tensor(x_scale, dtype=DTYPE))
        self.register_buffer("u_scale", torch.tensor(u_scale, dtype=DTYPE))
        self.register_buffer("loss_w", torch.ones(N, dtype=DTYPE))
        # entries held fixed (mask 1) in A and in B, with their values; applied by fix_()
        self.register_buffer("A_mask", torch.zeros(N, N, dtype=DTYPE))
        self.register_buffer("A_fixed", torch.zeros(N, N, dtype=DTYPE))
        self.register_buffer("B_mask", torch.zeros(N, self.m, dtype=DTYPE))
        self.register_buffer("B_fixed", torch.zeros(N, self.m, dtype=DTYPE))
        self.encoder = nn.Sequential(
            nn.Linear(n, cfg.hidden, dtype=DTYPE), nn.Tanh(),
            nn.Linear(cfg.hidden, cfg.hidden, dtype=DTYPE), nn.Tanh(),
            nn.Linear(cfg.hidden, cfg.lifted, dtype=DTYPE),
        )
        self.A = nn.Parameter(torch.eye(N, dtype=DTYPE))  # near identity: a small dt moves little
        if kind == "momentum":
            # known, not learned: p+ = p + dt u in physical units -> rows of p get dt * su / sp here
            b = torch.zeros(N, self.m, dtype=DTYPE)
            b[self.m:n] = torch.diag(torch.tensor(dt * u_scale / x_scale[self.m:], dtype=DTYPE))
            self.register_buffer("B", b)
        elif kind == "nlk":
            self.B = nn.Parameter(1e-3 * torch.randn(N, self.m, dtype=DTYPE))
        else:
            self.B = nn.Parameter(1e-3 * torch.randn(N, (N + 1) * self.m, dtype=DTYPE))  # over kron([z; 1], u)

    def fix_(self) -> None:
        """Put the fixed entries (gain prior) back after an optimiser step or a least-squares fit."""
        with torch.no_grad():
            self.A.copy_(self.A * (1 - self.A_mask) + self.A_fixed * self.A_mask)
            if isinstance(self.B, nn.Parameter) and self.kind == "nlk":
                self.B.copy_(self.B * (1 - self.B_mask) + self.B_fixed * self.B_mask)

    def lift(self, xn: torch.Tensor) -> torch.Tensor:
        return torch.cat([xn, self.encoder(xn)], dim=-1)

    @staticmethod
    def bilinear_features(z: torch.Tensor, un: torch.Tensor) -> torch.Tensor:
        """kron([z; 1], u) row by row: what NBK's B multiplies."""
        z1 = torch.cat([z, z.new_ones(z.shape[:-1] + (1,))], dim=-1)
        return (z1.unsqueeze(-1) * un.unsqueeze(-2)).reshape(*z.shape[:-1], -1)

    def step(self, z: torch.Tensor, un: torch.Tensor) -> torch.Tensor:
        if self.kind == "nbk":
            return z @ self.A.T + self.bilinear_features(z, un) @ self.B.T
        return z @ self.A.T + un @ self.B.T

    def encoder_weights(self) -> list[torch.Tensor]:
        return [m.weight for m in self.encoder if isinstance(m, nn.Linear)]

    def param_count(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def export(self, meta: dict, dt: float) -> KoopmanModel:
        """Physical-unit model: A = S A_n S^-1, B = S B_n (...) with S = diag(x_scale, 1)."""
        with torch.no_grad():
            sx = self.x_scale.numpy()
            su = self.u_scale.numpy()
            s = np.concatenate([sx, np.ones(self.P)])
            A = (s[:, None] * self.A.numpy()) / s[None, :]
            if self.kind == "momentum":
                B = np.zeros((self.N, self.m))
                B[self.m:self.n] = np.eye(self.m) * dt  # exactly the paper's known B, not a round trip
            elif self.kind == "nlk":
                B = s[:, None] * self.B.numpy() / su[None, :]
            else:
                # B_n kron([z_n; 1], u_n) = B_n kron([S^-1 z; 1], u/su) = B_n (diag(1/s, 1) kron diag(1/su)) kron([z; 1], u)
                B = s[:, None] * self.B.numpy() * np.kron(np.append(1.0 / s, 1.0), 1.0 / su)[None, :]
            C = np.zeros((self.n, self.N))
            C[:, :self.n] = np.eye(self.n)
            layers = [m for m in self.encoder if isinstance(m, nn.Linear)]
            return KoopmanModel(A, B, C, sx.copy(), [l.weight.numpy().copy() for l in layers],
                                [l.bias.numpy().copy() for l in layers], meta)


# ---------------------------------------------------------------- data


def trajectory_states(kind: str, trajs: list[Trajectory], robot: str) -> list[np.ndarray]:
    pr = None
    if MODELS[kind] == "momentum":
        from harness.model.dynamics import pin_robot
        from harness.model.robots import load_robot

        pr = pin_robot(load_robot(robot))
    return [to_state(MODELS[kind], t.q, t.dq, pr) for t in trajs]


def _windows(xs: list[np.ndarray], us: list[np.ndarray], h: int, rng: np.random.Generator | None):
    """Non-overlapping windows (random phase per trajectory when rng is given): (W, h+1, n), (W, h, m)."""
    xw, uw = [], []
    for x, u in zip(xs, us):
        last = len(u) - h  # last start index
        if last < 0:
            continue
        off = int(rng.integers(0, min(h, last + 1))) if rng is not None else 0
        starts = np.arange(off, last + 1, h)
        idx = starts[:, None] + np.arange(h + 1)[None, :]
        xw.append(x[idx])
        uw.append(u[idx[:, :-1]])
    if not xw:
        raise ValueError(f"no trajectory is longer than the training horizon of {h} steps")
    return np.concatenate(xw), np.concatenate(uw)


def _loss(net: KoopmanNet, xw: torch.Tensor, uw: torch.Tensor, cfg: TrainConfig, passive: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """(prediction, lifting) losses over a batch of windows."""
    z_true = net.lift(xw)  # (W, h+1, N)
    z = z_true[:, 0]
    pred = xw.new_zeros(())
    lift = xw.new_zeros(())
    w = net.loss_w  # (N,): 1 for "state" weighting
    for k in range(uw.shape[1]):
        z = z @ net.A.T if passive else net.step(z, uw[:, k])
        pred = pred + (w[:net.n] * (z[:, :net.n] - xw[:, k + 1]) ** 2).mean()
        lift = lift + (w * (z - z_true[:, k + 1]) ** 2).mean()
    h = uw.shape[1]
    return pred / h, lift / h


def _lstsq_fit(net: KoopmanNet, xs_n: list[np.ndarray], us_n: list[np.ndarray], passive: bool) -> None:
    """A (momentum: with its known B; NLK/NBK: A and B) by one-step least squares on the lifted training
    data, in normalised coordinates (EDMD): z_{k+1} ~ A z_k + B u_k. Row by row, so no coordinate
    weighting enters. Small ridge for conditioning."""
    with torch.no_grad():
        X = torch.tensor(np.concatenate([x[:-1] for x in xs_n]), dtype=DTYPE)
        Y = torch.tensor(np.concatenate([x[1:] for x in xs_n]), dtype=DTYPE)
        U = torch.tensor(np.concatenate(us_n), dtype=DTYPE)
        Z, Zp = net.lift(X), net.lift(Y)
        if net.kind == "momentum" or passive:
            F, T = Z, (Zp if passive else Zp - U @ net.B.T)
        elif net.kind == "nlk":
            F, T = torch.cat([Z, U], dim=1), Zp
        else:
            F, T = torch.cat([Z, net.bilinear_features(Z, U)], dim=1), Zp
        cols = F.shape[1]
        fixed = torch.zeros(net.N, cols, dtype=DTYPE)
        vals = torch.zeros(net.N, cols, dtype=DTYPE)
        fixed[:, :net.N], vals[:, :net.N] = net.A_mask, net.A_fixed
        if net.kind == "nlk" and not passive:
            fixed[:, net.N:], vals[:, net.N:] = net.B_mask, net.B_fixed
        W = torch.zeros(net.N, cols, dtype=DTYPE)
        # rows with the same fixed columns are solved together
        groups: dict[bytes, list[int]] = {}
        for r in range(net.N):
            groups.setdefault(fixed[r].numpy().astype(bool).tobytes(), []).append(r)
        for key, rows in groups.items():
            free = ~torch.tensor(np.frombuffer(key, dtype=bool).copy())
            Tr = T[:, rows] - F @ (vals[rows] * fixed[rows]).T
            Ff = F[:, free]
            G = Ff.T @ Ff / len(Ff)
            G = G + 1e-10 * torch.trace(G) / len(G) * torch.eye(len(G), dtype=DTYPE)
            Wr = torch.linalg.solve(G, Ff.T @ Tr / len(Ff)).T
            Wfull = (vals[rows] * fixed[rows]).clone()
            Wfull[:, free] = Wr
            W[rows] = Wfull
        net.A.copy_(W[:, :net.N])
        if isinstance(net.B, nn.Parameter):
            net.B.copy_(W[:, net.N:])
        net.fix_()


def _apply_gain_prior(net: KoopmanNet, gain: np.ndarray, x_scale: np.ndarray, u_scale: np.ndarray) -> None:
    """Fix the input-to-motion block to ``gain`` (physical units, dt * mean M^-1): momentum A's q <- p
    block (A_n = S^-1 A S), NLK B's dq rows (B_n = S^-1 B diag(u_scale))."""
    m = net.m
    with torch.no_grad():
        net.A_mask.zero_()
        net.B_mask.zero_()
        if net.kind == "momentum":
            net.A_mask[:m, m:net.n] = 1.0
            net.A_fixed[:m, m:net.n] = torch.tensor(gain * x_scale[None, m:] / x_scale[:m, None], dtype=DTYPE)
        else:
            net.B_mask[m:net.n] = 1.0
            net.B_fixed[m:net.n] = torch.tensor(gain * u_scale[None, :] / x_scale[m:, None], dtype=DTYPE)
    net.fix_()


def _check_options(kind: str, cfg: TrainConfig, passive: bool, train: Dataset, val: Dataset) -> None:
    if kind not in MODELS:
        raise ValueError(f"unknown model {kind!r}; choose from {', '.join(MODELS)}")
    if passive and kind != "momentum":
        raise ValueError(f"--passive is for the momentum model only: {kind} learns B, which zero-torque data cannot identify")
    if train.robot != val.robot or abs(train.dt - val.dt) > 1e-12:
        raise ValueError("training and validation data come from different robots or rates")
    if cfg.loss_weight not in ("state", "delta"):
        raise ValueError(f"loss_weight {cfg.loss_weight!r}: expected 'state' or 'delta'")
    if cfg.gain_prior not in ("none", "mean-inertia", "auto"):
        raise ValueError(f"gain_prior {cfg.gain_prior!r}: expected 'none', 'mean-inertia' or 'auto'")
    if cfg.prior_for(kind) == "mean-inertia" and kind == "nbk":
        raise ValueError("gain_prior mean-inertia is for the momentum and NLK models")
    if cfg.lstsq not in ("none", "init", "final", "both"):
        raise ValueError(f"lstsq {cfg.lstsq!r}: expected none, init, final or both")


def _mean_inverse_inertia_gain(train: Dataset, cfg: TrainConfig) -> np.ndarray:
    """dt E[M(q)^-1] over (up to 5000 of) the training poses: the input-to-motion gain the prior fixes."""
    from harness.model.dynamics import mass_matrix, pin_robot
    from harness.model.robots import load_robot

    pr = pin_robot(load_robot(train.robot))
    qs = np.concatenate([t.q for t in train.trajectories])
    pick = np.random.default_rng(cfg.seed).choice(len(qs), min(len(qs), 5000), replace=False)
    return train.dt * np.mean([np.linalg.inv(mass_matrix(pr, qs[i])) for i in pick], axis=0)


@dataclass
class _Fit:
    """What the epochs work on: the net, the normalised training windows' sources and the validation windows."""

    net: "KoopmanNet"
    xs_n: list[np.ndarray]
    us_n: list[np.ndarray]
    vxw: torch.Tensor
    vuw: torch.Tensor
    x_scale: np.ndarray
    u_scale: np.ndarray
    n: int


def _setup(kind: str, train: Dataset, val: Dataset, cfg: TrainConfig) -> _Fit:
    xs = trajectory_states(kind, train.trajectories, train.robot)
    us = [t.u for t in train.trajectories]
    xall, uall = np.concatenate(xs), np.concatenate(us)
    x_scale = np.maximum(xall.std(axis=0), 1e-6)
    u_std = uall.std(axis=0)
    u_scale = np.where(u_std > 1e-9, u_std, 1.0)  # passive data: u = 0, any scale will do
    n = xall.shape[1]
    net = KoopmanNet(kind, n, cfg, x_scale, u_scale, train.dt)

    def norm(xl, ul):
        return [x / x_scale for x in xl], [u / u_scale for u in ul]

    xs_n, us_n = norm(xs, us)
    vx, vu = norm(trajectory_states(kind, val.trajectories, val.robot), [t.u for t in val.trajectories])
    vxw, vuw = (torch.tensor(a, dtype=DTYPE) for a in _windows(vx, vu, cfg.horizon, None))
    if cfg.loss_weight == "delta":
        dstd = np.maximum(np.concatenate([np.diff(x, axis=0) for x in xs_n]).std(axis=0), 1e-9)
        wx = 1.0 / dstd ** 2
        net.loss_w[:n] = torch.tensor(wx / wx.mean(), dtype=DTYPE)
    return _Fit(net, xs_n, us_n, vxw, vuw, x_scale, u_scale, n)


def _val_loss(f: _Fit, cfg: TrainConfig, passive: bool) -> tuple[float, float]:
    """(total validation loss, its prediction part)."""
    with torch.no_grad():
        vp, vl = _loss(f.net, f.vxw, f.vuw, cfg, passive)
    return float(cfg.a1 * vp + cfg.a2 * vl), float(vp)


def _epochs(f: _Fit, kind: str, cfg: TrainConfig, passive: bool, rng: np.random.Generator,
            say: Callable[[str], None]) -> tuple[tuple[float, int, dict | None], list[dict], float]:
    """Adam over rollout windows with early stopping on validation; returns (best (val, epoch, state)), history, t0."""
    net = f.net
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    sched = None
    if cfg.lr_min is not None:
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, cfg.epochs), eta_min=cfg.lr_min)
    best: tuple[float, int, dict | None] = (float("inf"), 0, None)
    v0, vp0 = _val_loss(f, cfg, passive)  # epoch 0: the untrained model, the yardstick for "validation loss falls"
    history: list[dict] = [{"epoch": 0, "train": float("nan"), "val": v0, "val_pred": vp0}]
    t0 = time.monotonic()
    for epoch in range(1, cfg.epochs + 1):
        xw, uw = _windows(f.xs_n, f.us_n, cfg.horizon, rng)
        order = rng.permutation(len(xw))
        net.train()
        tot = 0.0
        for i in range(0, len(order), cfg.batch):
            b = order[i:i + cfg.batch]
            bx, bu = torch.tensor(xw[b], dtype=DTYPE), torch.tensor(uw[b], dtype=DTYPE)
            pred, lift = _loss(net, bx, bu, cfg, passive)
            ws = net.encoder_weights()
            reg = cfg.g1 * sum(w.abs().sum() for w in ws) + cfg.g2 * sum((w ** 2).sum() for w in ws)
            loss = cfg.a1 * pred + cfg.a2 * lift + reg
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot += float((cfg.a1 * pred + cfg.a2 * lift).detach()) * len(b)
        net.eval()
        v, vp = _val_loss(f, cfg, passive)
        history.append({"epoch": epoch, "train": tot / len(order), "val": v, "val_pred": vp})
        if sched is not None:
            sched.step()
        if v < best[0]:
            best = (v, epoch, {k: t.detach().clone() for k, t in net.state_dict().items()})
        el = time.monotonic() - t0
        left = el / epoch * (cfg.epochs - epoch)
        say(f"{kind} epoch {epoch}/{cfg.epochs}  train {tot / len(order):.3e}  val {v:.3e} "
            f"(best {best[0]:.3e} @ {best[1]})  {el / epoch:.2f} s/epoch  ~{left / 60:.1f} min left")
        if not np.isfinite(v) or epoch - best[1] >= cfg.patience:
            say(f"{kind}: stopping at epoch {epoch} (no validation gain for {epoch - best[1]} epochs)")
            break
    return best, history, t0


def train_model(
    kind: str,
    train: Dataset,
    val: Dataset,
    cfg: TrainConfig = TrainConfig(),
    *,
    passive: bool = False,
    say: Callable[[str], None] = lambda s: None,
    extra_meta: dict | None = None,
) -> TrainResult:
    _check_options(kind, cfg, passive, train, val)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    f = _setup(kind, train, val, cfg)
    net, n = f.net, f.n
    prior = (_mean_inverse_inertia_gain(train, cfg), n // 2) if cfg.prior_for(kind) == "mean-inertia" else None
    if cfg.lstsq in ("init", "both"):
        _lstsq_fit(net, f.xs_n, f.us_n, passive)

    best, history, t0 = _epochs(f, kind, cfg, passive, rng, say)
    net.load_state_dict(best[2])
    if prior is not None:
        _apply_gain_prior(net, prior[0], f.x_scale, f.u_scale)
        v, _ = _val_loss(f, cfg, passive)
        say(f"{kind}: gain prior applied after training: val {v:.3e} (was {best[0]:.3e})")
        best = (v, best[1], {k: t.detach().clone() for k, t in net.state_dict().items()})
    lstsq_final = None
    if cfg.lstsq in ("final", "both"):
        _lstsq_fit(net, f.xs_n, f.us_n, passive)
        v, _ = _val_loss(f, cfg, passive)
        kept = bool(np.isfinite(v) and v < best[0])
        say(f"{kind}: least-squares A after training: val {v:.3e} vs {best[0]:.3e} -> "
            f"{'kept' if kept else 'discarded'}")
        lstsq_final = {"val": v, "kept": kept}
        if kept:
            best = (v, best[1], None)
        else:
            net.load_state_dict(best[2])
    seconds = time.monotonic() - t0
    meta = {
        "model": kind, "state": MODELS[kind], "robot": robot_label(train.robot), "nq": n // 2, "dt": train.dt,
        "lifted": cfg.lifted, "activation": "tanh", "passive": passive, "data_hash": train.data_hash,
        "params": net.param_count(), "train_seconds": seconds, "best_epoch": best[1], "best_val": best[0],
        "epochs_run": len(history) - 1, "lstsq_final": lstsq_final,
        "config": asdict(cfg), "train_trajectories": [t.name for t in train.trajectories],
        "val_trajectories": [t.name for t in val.trajectories], **(extra_meta or {}),
    }
    return TrainResult(net.export(meta, train.dt), history, best[0], best[1], seconds, net.param_count(), net)


def train_from_folder(data: str | Path, kind: str, out: str | Path, cfg: TrainConfig = TrainConfig(), *,
                      passive: bool = False, val_fraction: float = 0.15, test_fraction: float = 0.15,
                      say: Callable[[str], None] = lambda s: None, extra_meta: dict | None = None) -> TrainResult:
    ds = load_folder(data)
    split = split_by_trajectory(len(ds.trajectories), val_fraction, test_fraction, cfg.seed)
    say(f"{data}: {len(ds.trajectories)} trajectories of {ds.robot} at {1 / ds.dt:g} Hz "
        f"(train {len(split.train)}, val {len(split.val)}, test {len(split.test)} held out)")
    res = train_model(kind, ds.subset(split.train), ds.subset(split.val), cfg, passive=passive, say=say,
                      extra_meta={"data_folder_hash": ds.data_hash,
                                  "test_trajectories": [ds.trajectories[i].name for i in split.test],
                                  **(extra_meta or {})})
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    save_model(res.model, out)
    res.test = ds.subset(split.test)
    return res
