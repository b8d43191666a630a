"""Open-loop prediction benchmark: momentum Koopman vs NLK vs NBK (issue 3).

  .venv/bin/python bench/prediction.py --quick      # 3R and 4R, small data, < 10 min on 2 cores
  .venv/bin/python bench/prediction.py --quick --excitation torque_noise   # data whose torques do not track g(q), M(q)
  .venv/bin/python bench/prediction.py --medium     # (a) for 3R and 4R only, 100 trajectories each
  .venv/bin/python bench/prediction.py              # (a) 3R..7R x 100, (b) 4R x 25..250, (c) FR3

Data are real harness runs (hil collect) kept under --data (default bench/data);
a second call reuses them. Per robot the trajectories are split once, by index:
the last n_test are the test set, the n_val before them validation, the rest the
training pool ((b) trains on its first K). Hyperparameters are fixed here, the
same for the three models; early stopping looks at validation only; the test
set is read once, for the table.

Training budget: ``epochs`` is a cap, not the budget; each model stops at its
own validation optimum (patience 20) and the table says at which epoch, so a
model whose best epoch is the cap was still learning. The first version (60
epochs, batch 256: 5 Adam steps an epoch on 24 trajectories) stopped the
momentum model while it was still improving (best epoch = last in every cell),
so it compared a half-trained momentum model with converged baselines. Batch 64
and a 400-epoch cap were chosen on the validation trajectories (3R), not on
the test ones.

Common coordinates. The three models predict different state variables
(momentum: [q, p = M(q) dq]; NLK, NBK: [q, dq]), so every prediction is turned
into both (q, dq) and (q, p) (momentum: dq_hat = M(q_hat)^-1 p_hat; explicit:
p_hat = M(q_hat) dq_hat, each at the model's own predicted q) and scored on the
same test points: steps 1..H of the horizon from start points every 25 steps
of every test trajectory. The headline score is

  err = sqrt((E_q + E_v) / 2),
  E_q = mean over points and joints of ((q_hat_i - q_i) / sd(q_i))^2,
  E_v = mean over points of |dq_hat - dq|^2_M(q) / mean_train(|dq|^2_M(q)),

with |v|^2_M(q) = v' M(q) v (twice the kinetic energy, M at the true q). Why
that velocity metric: it is the arm's own (kinetic-energy) metric, so it does
not depend on which velocity coordinate a model uses: to first order in the
error |dq_hat - dq|_M = |p_hat - p|_M^-1, the same number in dq or in p.
At 1 s the q errors are not small, so the p form is reported too ("kinetic via
p": |p_hat - p|^2_M(q)^-1, same normaliser); the headline keeps the dq form,
the velocity a controller measures.
Per-coordinate standardisation is not coordinate-free: in (q, dq) a light
distal link's velocity counts as much as the shoulder's, and every momentum
error reaches it through M(q_hat)^-1 (up to 1/0.004 kg m^2 on the 3R); in
(q, p) it is the other way round (p of a light link has a small sd). Both of
those are reported alongside, as "std (q,dq)" and "std (q,p)" (the same
formula with each coordinate of the velocity part divided by its training sd
instead of the M metric), and "q only" (E_q alone: no velocity coordinate at
all). The M(q) comes from pinocchio, which agrees with the MuJoCo plant to
1e-12 (tests/test_robots.py). A diverged rollout scores 1e6, not NaN.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from controller.koopman.dataset import Dataset, load_folder  # noqa: E402
from controller.koopman.model import KoopmanModel, to_q_dq, to_state  # noqa: E402
from harness.collect import collect  # noqa: E402
from harness.dynamics import mass_matrix, pin_robot  # noqa: E402
from harness.robots import load_robot  # noqa: E402

MODELS = ("momentum", "nlk", "nbk")
EXCITATION_MODES = ("computed_torque", "torque_noise")
START_EVERY = 25


@dataclass
class Plan:
    robots_a: list[str]
    n_train_a: int
    sizes_b: list[int]
    fr3: bool
    n_val: int
    n_test: int
    steps: int
    epochs: int
    horizon_s: float


QUICK = Plan(["serial_3r", "serial_4r"], 24, [8, 16], False, 6, 6, 500, 400, 1.0)
MEDIUM = Plan(["serial_3r", "serial_4r"], 100, [], False, 15, 15, 1000, 400, 1.0)  # (a) at paper size, 3R and 4R only
FULL = Plan(["serial_3r", "serial_4r", "serial_5r", "serial_6r", "serial_7r"], 100, [25, 50, 100, 150, 250], True,
            15, 15, 1000, 500, 1.0)


METRICS = ("kinetic", "kinetic via p", "std (q,dq)", "std (q,p)", "q only")


def velocity_scales(train: Dataset, pr) -> dict:
    """Training-pool normalisers: sd of q, dq, p per joint and the RMS kinetic norm of dq."""
    q = np.concatenate([t.q for t in train.trajectories])
    dq = np.concatenate([t.dq for t in train.trajectories])
    M = np.stack([mass_matrix(pr, qi) for qi in q])
    p = np.einsum("tij,tj->ti", M, dq)
    return {"q": q.std(0), "dq": dq.std(0), "p": p.std(0), "ke": float(np.mean(np.einsum("ti,tij,tj->t", dq, M, dq)))}


def evaluate(model: KoopmanModel, test: Dataset, sc: dict, h: int, pr) -> dict:
    """Open-loop errors over steps 1..h in every coordinate system of the docstring: {metric: rmse}."""
    eq, ev_ke, ev_kp, ev_dq, ev_p = [], [], [], [], []
    for t in test.trajectories:
        starts = np.arange(0, len(t.u) - h + 1, START_EVERY)
        if starts.size == 0:
            continue
        x0 = to_state(model.state, t.q[starts], t.dq[starts], pr)
        u = np.stack([t.u[s:s + h] for s in starts], axis=1)  # (h, S, m)
        xs = model.rollout(x0, u)[1:]  # (h, S, n)
        flat = xs.reshape(-1, xs.shape[-1])
        idx = (starts[None, :] + np.arange(1, h + 1)[:, None]).reshape(-1)
        with np.errstate(all="ignore"):
            ok = np.all(np.isfinite(flat), axis=1) & np.all(np.abs(flat) < 1e6, axis=1)
            safe = np.where(ok[:, None], flat, np.concatenate([t.q[idx], t.dq[idx]], axis=1))
            q_hat, dq_hat = to_q_dq(model.state, safe, pr)
            M_hat = np.stack([mass_matrix(pr, qi) for qi in q_hat])
            M_true = np.stack([mass_matrix(pr, qi) for qi in t.q[idx]])
            p_hat = safe[:, q_hat.shape[1]:] if model.state == "momentum" else np.einsum("tij,tj->ti", M_hat, dq_hat)
            p_true = np.einsum("tij,tj->ti", M_true, t.dq[idx])
            dv = dq_hat - t.dq[idx]
            bad = ~ok[:, None]
            eq.append(np.where(bad, 1e6, (q_hat - t.q[idx]) / sc["q"]))
            ev_ke.append(np.where(ok, np.einsum("ti,tij,tj->t", dv, M_true, dv) / sc["ke"], 1e12))
            dp = p_hat - p_true
            ev_kp.append(np.where(ok, np.einsum("ti,ti->t", dp, np.linalg.solve(M_true, dp[..., None])[..., 0]) / sc["ke"], 1e12))
            ev_dq.append(np.where(bad, 1e6, dv / sc["dq"]))
            ev_p.append(np.where(bad, 1e6, (p_hat - p_true) / sc["p"]))
    e_q = float(np.mean(np.concatenate(eq) ** 2))
    e_ke = float(np.mean(np.concatenate(ev_ke)))
    return {"kinetic": float(np.sqrt((e_q + e_ke) / 2)),
            "kinetic via p": float(np.sqrt((e_q + np.mean(np.concatenate(ev_kp))) / 2)),
            "std (q,dq)": float(np.sqrt((e_q + np.mean(np.concatenate(ev_dq) ** 2)) / 2)),
            "std (q,p)": float(np.sqrt((e_q + np.mean(np.concatenate(ev_p) ** 2)) / 2)),
            "q only": float(np.sqrt(e_q))}


def run_cell(label: str, train: Dataset, val: Dataset, test: Dataset, plan: Plan, cfg_kw: dict, say) -> dict:
    from controller.koopman.train import TrainConfig, train_model

    robot = load_robot(train.robot)
    pr = pin_robot(robot)
    sc = velocity_scales(train, pr)
    h = int(round(plan.horizon_s / train.dt))
    row = {"cell": label}
    for kind in MODELS:
        cfg = TrainConfig(epochs=plan.epochs, **cfg_kw)
        res = train_model(kind, train, val, cfg)
        errs = evaluate(res.model, test, sc, h, pr)
        row[kind] = {"err": errs["kinetic"], "errs": errs, "params": res.params, "seconds": res.seconds,
                     "epoch": res.best_epoch, "epochs_run": len(res.history) - 1}
        say(f"  {label} {kind}: test error " + ", ".join(f"{k} {v:.4f}" for k, v in errs.items())
            + f"; {res.params} params, {res.seconds:.1f} s (best epoch {res.best_epoch} of {len(res.history) - 1})")
    return row


def split(ds: Dataset, n_val: int, n_test: int):
    n = len(ds.trajectories)
    test = ds.subset(range(n - n_test, n))
    val = ds.subset(range(n - n_test - n_val, n - n_test))
    return list(range(n - n_test - n_val)), val, test


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--medium", action="store_true", help="(a) for 3R and 4R only, at 100 trajectories of 1000 steps")
    p.add_argument("--data", type=Path, default=ROOT / "bench" / "data")
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "out")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--excitation", choices=EXCITATION_MODES, default="computed_torque",
                   help="Excitation mode of the collected data (harness.scenario.Excitation.mode); a mode other "
                        "than the default gets its own data folders and output files")
    args = p.parse_args()
    plan = QUICK if args.quick else MEDIUM if args.medium else FULL
    tag = "quick" if args.quick else "medium" if args.medium else "full"
    if args.excitation != "computed_torque":
        tag += "_" + args.excitation  # bench/data/quick_torque_noise_serial_3r, bench/out/prediction_quick_torque_noise.md
    args.out.mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()

    def say(s: str) -> None:
        print(f"[{time.monotonic() - t_start:6.0f} s] {s}", file=sys.stderr, flush=True)

    cfg_kw = {"threads": args.threads}
    extra = plan.n_val + plan.n_test
    need = {r: plan.n_train_a + extra for r in plan.robots_a}
    if plan.sizes_b:
        need["serial_4r"] = max(need.get("serial_4r", 0), max(plan.sizes_b) + extra)
    if plan.fr3:
        need["fr3"] = plan.n_train_a + extra
    data = {}
    for robot, n in need.items():
        folder = args.data / f"{tag}_{robot}"
        collect(robot, n, "actuated", folder, jobs=args.jobs, steps=plan.steps, seed=1, say=say,
                excitation=args.excitation)
        data[robot] = load_folder(folder)

    rows_a, rows_b = [], []
    for robot in plan.robots_a + (["fr3"] if plan.fr3 else []):
        pool, val, test = split(data[robot], plan.n_val, plan.n_test)
        say(f"(a) {robot}: {plan.n_train_a} training trajectories")
        rows_a.append(run_cell(robot, data[robot].subset(pool[:plan.n_train_a]), val, test, plan, cfg_kw, say))
    for k in plan.sizes_b:
        pool, val, test = split(data["serial_4r"], plan.n_val, plan.n_test)
        say(f"(b) serial_4r: {k} training trajectories")
        rows_b.append(run_cell(f"4R K={k}", data["serial_4r"].subset(pool[:k]), val, test, plan, cfg_kw, say))

    lines = [f"## Prediction benchmark ({tag}): open-loop RMSE over a {plan.horizon_s:g} s horizon, test trajectories",
             "", "Headline: kinetic metric (q standardised, velocity in the M(q) norm; see the docstring).",
             "", "| cell | momentum | NLK | NBK | params (mom / NLK / NBK) | train s (mom / NLK / NBK) "
             "| best epoch (mom / NLK / NBK) | winner |", "|---|---|---|---|---|---|---|---|"]
    wins = 0
    rows = rows_a + rows_b
    for r in rows:
        errs = {k: r[k]["err"] for k in MODELS}
        winner = min(errs, key=errs.get)
        wins += winner == "momentum"
        lines.append(f"| {r['cell']} | {errs['momentum']:.4f} | {errs['nlk']:.4f} | {errs['nbk']:.4f} | "
                     f"{' / '.join(str(r[k]['params']) for k in MODELS)} | "
                     f"{' / '.join('%.0f' % r[k]['seconds'] for k in MODELS)} | "
                     f"{' / '.join('%d of %d' % (r[k]['epoch'], r[k]['epochs_run']) for k in MODELS)} | {winner} |")
    lines += ["", "The same predictions in the other coordinate systems (momentum / NLK / NBK; winner):", "",
              "| cell | " + " | ".join(METRICS[1:]) + " |", "|---|" + "---|" * (len(METRICS) - 1)]
    other_wins = {m: 0 for m in METRICS[1:]}
    for r in rows:
        cells = []
        for m in METRICS[1:]:
            e = {k: r[k]["errs"][m] for k in MODELS}
            w = min(e, key=e.get)
            other_wins[m] += w == "momentum"
            cells.append(" / ".join(f"{e[k]:.3f}" for k in MODELS) + f"; {w}")
        lines.append(f"| {r['cell']} | " + " | ".join(cells) + " |")
    lines += ["", "momentum wins in the other metrics: " + ", ".join(f"{m} {w} of {len(rows)}" for m, w in other_wins.items())]
    lines += ["", f"total time {time.monotonic() - t_start:.0f} s", f"momentum wins {wins} of {len(rows)}"]
    text = "\n".join(lines)
    (args.out / f"prediction_{tag}.md").write_text(text + "\n")
    _plot(rows_a, rows_b, args.out / f"prediction_{tag}.png")
    print(text)
    return 0


def _plot(rows_a: list[dict], rows_b: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    x = np.arange(len(rows_a))
    for i, k in enumerate(MODELS):
        axes[0].bar(x + (i - 1) * 0.27, [r[k]["err"] for r in rows_a], 0.27, label=k)
    axes[0].set_xticks(x, [r["cell"] for r in rows_a])
    axes[0].set_ylabel("test RMSE (kinetic metric)")
    axes[0].set_title("(a) by robot")
    axes[0].legend()
    if rows_b:
        ks = [int(r["cell"].split("=")[1]) for r in rows_b]
        for k in MODELS:
            axes[1].plot(ks, [r[k]["err"] for r in rows_b], "o-", label=k)
        axes[1].set_xlabel("training trajectories (4R)")
        axes[1].set_title("(b) by data size")
        axes[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
