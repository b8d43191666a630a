"""Open-loop prediction benchmark: momentum Koopman vs NLK vs NBK.

  .venv/bin/python bench/prediction.py --quick      # 3R and 4R, small data, < 10 min on 2 cores
  .venv/bin/python bench/prediction.py --quick --excitation computed_torque   # data from the computed-torque excitation (see Data)
  .venv/bin/python bench/prediction.py --medium     # (a) for 3R and 4R only, 100 trajectories each
  .venv/bin/python bench/prediction.py              # (a) 3R..7R x 100, (b) 4R x 25..250, (c) FR3

Data are real harness runs (hil collect) kept under --data (default bench/data);
a second call reuses them. Per robot the trajectories are split once, by index:
the last n_test are the test set, the n_val before them validation, the rest the
training pool ((b) trains on its first K). Early stopping and the one
hyperparameter chosen here look at validation only; the test set is read once,
for the table. Trained models are kept under bench/out/prediction_<tag>_models,
named by a hash of what they were trained on and the training code, so an
interrupted run resumes and a changed metric re-scores without training.

Training budget: ``epochs`` is a cap, not the budget; each model stops at its
own validation optimum (patience 20) and the table says at which epoch, so a
model whose best epoch is the cap was still learning. 60 epochs of batch 256
(5 Adam steps an epoch on 24 trajectories) stop the momentum model while it is
still improving, which compares a half-trained momentum model with converged
baselines; batch 64 and the epoch cap were chosen on the validation
trajectories (3R), not on the test ones.

Training horizon (the number of steps the loss rolls out) and learning rate:
chosen per model on the validation trajectories of the two (a) cells 3R and 4R,
then used in every cell: first the horizon from ``train_horizons`` at the first
of ``train_lrs``, then the learning rate at that horizon. A 10-step loss is what
the controller models use (the MPC looks 0.38 s ahead), but scored over 1 s it
leaves the models no better than not predicting at all (the 'no motion' column); a
longer loss helps the three models by different amounts, so one fixed value
would pick the winner. The learning rate is searched too: at 1e-3 NBK's
training can diverge within a few epochs (on the 4R: best epoch 1 of 21), which
would compare against an untrained NBK.

Common coordinates (controller/koopman/scoring.py says it in full). Every
model is scored on the same test points, steps 1..H of the horizon from start
points every 25 steps of every test trajectory, by

  err = sqrt((E_q + E_v) / 2),   E_q: q error per joint over its training sd,

and, in the headline ("kinetic"), E_v = the velocity error in the arm's
kinetic-energy metric at the true q, in each model's own velocity coordinate:
|p_hat - p|^2_M(q)^-1 for momentum, |dq_hat - dq|^2_M(q) for NLK and NBK, over
mean_train |dq|^2_M(q). The two are the same quantity (|M^-1 dp|_M = |dp|_M^-1),
so neither model is converted to the other's coordinate through its own,
wrong, predicted q.

Why not convert one model's velocity to the other's: the momentum prediction
turned into velocity at the predicted q (dq_hat = M(q_hat)^-1 p_hat) and scored
so counts the q error twice, and only for the momentum model
(M(q_hat)^-1 reaches 1/0.004 kg m^2 on the 3R's light distal link); the mirror
form (p_hat = M(q_hat) dq_hat for NLK) does the same against the explicit
models. Both are reported ("kinetic, dq at q_hat", "kinetic, p at
q_hat"), with per-coordinate standardisations ("std own coords", the paper's
wording read literally: each model standardised in its own state; and "std
(q,dq)/(q,p) at q_hat") and "q only". M(q) comes from pinocchio, which agrees
with the MuJoCo plant to 1e-12 (tests/test_robots.py). A diverged rollout
scores 1e6 per coordinate, not NaN.

Data: the default excitation is torque_noise (gravity at the target, a fixed-
inertia PD pull, smooth noise). The computed-torque excitation makes u a
function of the state (u = M(q) a + h(q, dq)); test trajectories come from the
same controller, so a model with a learned B can fit that closed-loop
correlation instead of the arm, which a model with the arm's own fixed B cannot
(`--excitation computed_torque` keeps that data set for comparison).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing as mp
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from controller.koopman.dataset import Dataset, load_folder  # noqa: E402
from controller.koopman.model import KoopmanModel, to_state  # noqa: E402
from controller.koopman.scoring import METRICS, Scales, combine, squared_errors  # noqa: E402
from harness.model.dynamics import mass_matrix, pin_robot  # noqa: E402
from harness.model.robots import load_robot  # noqa: E402
from harness.run.collect import collect  # noqa: E402

MODELS = ("momentum", "nlk", "nbk")
EXCITATION_MODES = ("torque_noise", "computed_torque")  # the first is the default
START_EVERY = 25
PREFIXES = (0.1, 0.5, 1.0)  # the headline also over the first 10 % and 50 % of the horizon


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
    train_horizons: tuple[int, ...] = (10, 50, 100)  # loss horizons tried per model, picked on validation
    train_lrs: tuple[float, ...] = (1e-3, 3e-4)  # then learning rates; the first is TrainConfig's default


QUICK = Plan(["serial_3r", "serial_4r"], 24, [8, 16], False, 6, 6, 500, 400, 1.0)
MEDIUM = Plan(["serial_3r", "serial_4r"], 100, [], False, 15, 15, 1000, 400, 1.0)  # (a) at paper size, 3R and 4R only
FULL = Plan(["serial_3r", "serial_4r", "serial_5r", "serial_6r", "serial_7r"], 100, [25, 50, 100, 150, 250], True,
            15, 15, 1000, 500, 1.0)


def velocity_scales(train: Dataset, pr) -> Scales:
    q = np.concatenate([t.q for t in train.trajectories])
    dq = np.concatenate([t.dq for t in train.trajectories])
    return Scales.from_data(q, dq, np.stack([mass_matrix(pr, qi) for qi in q]))


def evaluate(model: KoopmanModel | None, test: Dataset, sc: Scales, h: int, pr,
             prefixes: tuple[float, ...] = (1.0,)) -> dict:
    """Open-loop errors in every metric of controller.koopman.scoring: {metric: rmse} over steps 1..h,
    plus {"at": {fraction: rmse of the headline metric over steps 1..fraction*h}}. ``model`` None scores
    the no-motion reference: q held at q_0, zero velocity."""
    terms: list[dict] = []
    for t in test.trajectories:
        starts = np.arange(0, len(t.u) - h + 1, START_EVERY)
        if starts.size == 0:
            continue
        idx = (starts[None, :] + np.arange(1, h + 1)[:, None]).reshape(-1)  # step-major: step 1 of all starts first
        n = t.q.shape[1]
        if model is None:
            state = "explicit"
            q0 = np.broadcast_to(t.q[starts], (h, starts.size, n)).reshape(-1, n)
            flat = np.concatenate([q0, np.zeros_like(q0)], axis=1)
        else:
            state = model.state
            x0 = to_state(model.state, t.q[starts], t.dq[starts], pr)
            u = np.stack([t.u[s:s + h] for s in starts], axis=1)  # (h, S, m)
            flat = model.rollout(x0, u)[1:].reshape(h * starts.size, -1)
        with np.errstate(all="ignore"):
            q_hat = np.where(np.isfinite(flat[:, :n]) & (np.abs(flat[:, :n]) < 1e6), flat[:, :n], t.q[idx])
        M_hat = np.stack([mass_matrix(pr, qi) for qi in q_hat])
        M_true = np.stack([mass_matrix(pr, qi) for qi in t.q[idx]])
        terms.append((starts.size, squared_errors(state, flat, t.q[idx], t.dq[idx], M_true, M_hat, sc)))
    out = combine([tm for _, tm in terms])
    out["at"] = {f: combine([{k: v[:max(1, int(round(f * h))) * S] for k, v in tm.items()} for S, tm in terms])["kinetic"]
                 for f in prefixes}
    return out


@dataclass
class Cell:
    label: str
    train: Dataset
    val: Dataset
    test: Dataset


Setting = tuple[int, float]  # (training horizon in steps, learning rate)


def _unit_key(kind: str, setting: Setting, cell: Cell, plan: Plan, threads: int) -> dict:
    horizon, lr = setting
    key = {"model": kind, "horizon": horizon, "train": cell.train.data_hash, "val": cell.val.data_hash,
           "epochs": plan.epochs, "threads": threads, "code": _training_code_hash()}
    if lr != plan.train_lrs[0]:  # the first rate stays out of the key: its models keep their cached names
        key["lr"] = lr
    return key


def _unit_paths(cache: Path, key: dict) -> tuple[Path, Path]:
    # named by what it was trained on, not by cell: (a)'s 4R and (b)'s K=100 are the same training
    stem = cache / f"{key['model']}_h{key['horizon']}_{hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]}"
    return stem.with_suffix(".npz"), stem.with_suffix(".json")


def _cached(cache: Path, key: dict) -> tuple[KoopmanModel, dict] | None:
    from controller.koopman.model import load_model

    npz, meta_path = _unit_paths(cache, key)
    if not (npz.exists() and meta_path.exists()):
        return None
    meta = json.loads(meta_path.read_text())
    return (load_model(npz), meta) if meta.get("key") == key else None


def _train_unit(kind: str, setting: Setting, train: Dataset, val: Dataset, epochs: int, threads: int, key: dict,
                cache: str) -> dict:
    """One training (a worker process): the model file and its figures go to the cache; returns the figures."""
    from controller.koopman.model import save_model
    from controller.koopman.train import TrainConfig, train_model

    horizon, lr = setting
    res = train_model(kind, train, val, TrainConfig(epochs=epochs, horizon=horizon, lr=lr, threads=threads,
                                                        # the paper's loss, as this benchmark has always measured it
                                                        loss_weight="state", lr_min=None, lstsq="none",
                                                        gain_prior="none"))
    meta = {"key": key, "params": res.params, "seconds": res.seconds, "epoch": res.best_epoch,
            "epochs_run": len(res.history) - 1}
    npz, meta_path = _unit_paths(Path(cache), key)
    save_model(res.model, npz)
    meta_path.write_text(json.dumps(meta, indent=1))  # last: a unit counts as done only with its figures
    return meta


def train_all(units: list[tuple[str, Setting, Cell]], plan: Plan, cache: Path, jobs: int, threads: int,
              say) -> dict:
    """Train every (model, setting, cell) not in the cache, ``jobs`` at a time, biggest first.
    Returns {(kind, setting, label): (model, meta)}."""
    cache.mkdir(parents=True, exist_ok=True)
    out, todo = {}, []
    for kind, h, cell in units:
        key = _unit_key(kind, h, cell, plan, threads)
        hit = _cached(cache, key)
        if hit is not None:
            out[(kind, h, cell.label)] = hit
        elif all(key != k for *_, k in todo):
            todo.append((kind, h, cell, key))
    todo.sort(key=lambda u: -sum(len(t.u) for t in u[2].train.trajectories))
    say(f"training: {len(out)} of {len(out) + len(todo)} models already trained, {len(todo)} to train, "
        f"{jobs} at a time")
    t0 = time.monotonic()
    with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
        futs = {pool.submit(_train_unit, kind, h, cell.train, cell.val, plan.epochs, threads, key, str(cache)):
                (kind, h, cell, key) for kind, h, cell, key in todo}
        for i, fut in enumerate(as_completed(futs), 1):
            kind, h, cell, key = futs[fut]
            meta = fut.result()  # a failed training is a failed benchmark: say so, do not fill the table
            say(f"  trained {cell.label} {kind} (horizon {h[0]}, lr {h[1]:g}): {meta['params']} params, "
                f"{meta['seconds']:.0f} s, best epoch {meta['epoch']} of {meta['epochs_run']}  "
                f"[{i}/{len(todo)}, {time.monotonic() - t0:.0f} s]")
    # what was just trained, under every label that asked for it (4R and 4R K=100 are one training)
    for kind, h, cell in units:
        if (kind, h, cell.label) not in out:
            out[(kind, h, cell.label)] = _cached(cache, _unit_key(kind, h, cell, plan, threads))
    return out


def select(dev: list[Cell], plan: Plan, trained: dict, candidates: dict[str, list[Setting]], what: str,
           say) -> tuple[dict, list[str]]:
    """Per model, the candidate setting with the lowest geometric mean of the headline metric on the dev
    cells' validation trajectories (never the test ones). Returns ({kind: setting}, markdown lines)."""
    lines = [f"{what}, chosen per model on validation trajectories of " + ", ".join(c.label for c in dev)
             + " (headline metric over the full horizon, geometric mean over the cells, then per cell):", "",
             "| model | candidates (horizon steps, learning rate): score (per cell) | chosen |", "|---|---|---|"]
    chosen = {}
    arms = {c.label: pin_robot(load_robot(c.train.robot)) for c in dev}
    scales = {c.label: velocity_scales(c.train, arms[c.label]) for c in dev}
    for kind in MODELS:
        scores, per = {}, {}
        for st in candidates[kind]:
            vals = []
            for c in dev:
                vals.append(evaluate(trained[(kind, st, c.label)][0], c.val, scales[c.label], _steps(plan, c),
                                     arms[c.label])["kinetic"])
            per[st] = vals
            scores[st] = float(np.exp(np.mean(np.log(vals))))
        chosen[kind] = min(scores, key=scores.get)
        lines.append(f"| {kind} | " + "; ".join(f"{st[0]}, {st[1]:g}: {scores[st]:.3f} ("
                                                + " / ".join(f"{v:.3f}" for v in per[st]) + ")"
                                                for st in candidates[kind]) + f" | {chosen[kind][0]}, {chosen[kind][1]:g} |")
        say(f"selection ({what}): {kind} -> {chosen[kind]}; " + ", ".join(f"{st}: {v:.3f}" for st, v in scores.items()))
    return chosen, lines


def linear_fit_residuals(ds: Dataset, pr, kind: str, n_traj: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """How far each state coordinate's one-step change is from linear in (x, u, 1): the RMS residual of the
    least-squares fit of x_{k+1} - x_k on [x_k, u_k, 1] over the RMS change, for the q rows and the
    velocity rows, in state kind ``kind``. No lifting: this is what the encoder has to make up for."""
    X, D, U = [], [], []
    for t in ds.trajectories[:n_traj]:
        x = to_state(kind, t.q, t.dq, pr)
        X.append(x[:-1])
        D.append(np.diff(x, axis=0))
        U.append(t.u)
    X, D, U = (np.concatenate(a) for a in (X, D, U))
    F = np.concatenate([X, U, np.ones((len(X), 1))], axis=1)
    W, *_ = np.linalg.lstsq(F, D, rcond=None)
    rel = np.sqrt(((D - F @ W) ** 2).mean(0)) / np.sqrt((D ** 2).mean(0))
    n = X.shape[1] // 2
    return rel[:n], rel[n:]


def why_lines(dev: list[Cell]) -> list[str]:
    lines = ["", "Why the state matters (training data of the dev cells, no lifting): residual of the best "
             "linear one-step fit of x_k+1 - x_k on [x_k, u_k, 1], over the RMS step, per joint. The "
             "momentum state makes the input channel exactly linear but its q rows (dq = M(q)^-1 p) "
             "nonlinear; in (q, dq) the q rows are linear to a few per cent. The encoder has to make up "
             "whatever is nonlinear here.", "",
             "| cell | state | q rows | velocity rows |", "|---|---|---|---|"]
    for c in dev:
        pr = pin_robot(load_robot(c.train.robot))
        for kind, name in (("explicit", "(q, dq)"), ("momentum", "(q, p)")):
            rq, rv = linear_fit_residuals(c.train, pr, kind)
            lines.append(f"| {c.label} | {name} | {' '.join(f'{v:.3f}' for v in rq)} | {' '.join(f'{v:.3f}' for v in rv)} |")
    return lines


def _steps(plan: Plan, cell: Cell) -> int:
    return int(round(plan.horizon_s / cell.train.dt))


def score_cell(cell: Cell, plan: Plan, chosen: dict, trained: dict) -> dict:
    pr = pin_robot(load_robot(cell.train.robot))
    sc = velocity_scales(cell.train, pr)
    h = _steps(plan, cell)
    row = {"cell": cell.label}
    for kind in MODELS:
        model, meta = trained[(kind, chosen[kind], cell.label)]
        errs = evaluate(model, cell.test, sc, h, pr, PREFIXES)
        row[kind] = {"err": errs["kinetic"], "errs": errs, **{k: meta[k] for k in ("params", "seconds", "epoch", "epochs_run")}}
    hold = evaluate(None, cell.test, sc, h, pr, PREFIXES)
    row["hold"] = {"err": hold["kinetic"], "errs": hold}
    return row


def _training_code_hash() -> str:
    """A kept model is reused only if the code that trained it is unchanged."""
    h = hashlib.sha256()
    for name in ("train.py", "model.py"):
        h.update((ROOT / "controller" / "koopman" / name).read_bytes())
    return h.hexdigest()[:16]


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
    p.add_argument("--jobs", type=int, default=2, help="runs collected and models trained in parallel (default 2)")
    p.add_argument("--threads", type=int, default=1, help="torch threads per training (default 1)")
    p.add_argument("--excitation", choices=EXCITATION_MODES, default=EXCITATION_MODES[0],
                   help="Excitation mode of the collected data (controller.excitation.ExcitationConfig.mode); a mode other "
                        "than the default gets its own data folders and output files")
    args = p.parse_args()
    plan = QUICK if args.quick else MEDIUM if args.medium else FULL
    tag = "quick" if args.quick else "medium" if args.medium else "full"
    if args.excitation != EXCITATION_MODES[0]:
        tag += "_" + args.excitation  # bench/data/quick_computed_torque_serial_3r, bench/out/prediction_quick_computed_torque.md
    args.out.mkdir(parents=True, exist_ok=True)
    cache = args.out / f"prediction_{tag}_models"  # trained models: a second call resumes, a new metric re-scores
    t_start = time.monotonic()

    def say(s: str) -> None:
        print(f"[{time.monotonic() - t_start:6.0f} s] {s}", file=sys.stderr, flush=True)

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

    def cell(label: str, robot: str, k: int) -> Cell:
        pool, val, test = split(data[robot], plan.n_val, plan.n_test)
        return Cell(label, data[robot].subset(pool[:k]), val, test)

    cells_a = [cell(r, r, plan.n_train_a) for r in plan.robots_a + (["fr3"] if plan.fr3 else [])]
    cells_b = [cell(f"4R K={k}", "serial_4r", k) for k in plan.sizes_b]
    dev = cells_a[:2]  # 3R and 4R at the (a) size

    # two rounds of coordinate search on the dev cells: the loss horizon at the first learning rate,
    # then the learning rate at that horizon
    lr0 = plan.train_lrs[0]
    cand = {k: [(h, lr0) for h in plan.train_horizons] for k in MODELS}
    trained = train_all([(k, st, c) for k in MODELS for st in cand[k] for c in dev], plan, cache, args.jobs,
                        args.threads, say)
    by_h, sel_lines = select(dev, plan, trained, cand, "Training horizon (steps of the multi-step loss)", say)
    cand = {k: [(by_h[k][0], lr) for lr in plan.train_lrs] for k in MODELS}
    trained.update(train_all([(k, st, c) for k in MODELS for st in cand[k] for c in dev], plan, cache,
                             args.jobs, args.threads, say))
    chosen, lr_lines = select(dev, plan, trained, cand, "Then the learning rate", say)
    sel_lines += ["", *lr_lines]
    trained.update(train_all([(k, chosen[k], c) for k in MODELS for c in cells_a + cells_b], plan, cache,
                             args.jobs, args.threads, say))
    rows_a = [score_cell(c, plan, chosen, trained) for c in cells_a]
    rows_b = [score_cell(c, plan, chosen, trained) for c in cells_b]
    for r in rows_a + rows_b:
        say(f"  {r['cell']}: " + ", ".join(f"{k} {r[k]['err']:.4f}" for k in (*MODELS, "hold")))

    lines = [f"## Prediction benchmark ({tag}): open-loop RMSE over a {plan.horizon_s:g} s horizon, test trajectories",
             "", "Headline: kinetic metric (q standardised; velocity error in the kinetic-energy norm at the true q, "
             "each model in its own velocity coordinate; see controller/koopman/scoring.py).",
             "'no motion' is the reference predictor q(t) = q_0, dq(t) = 0: a model that does not beat it "
             "predicts nothing useful at that horizon.", "", *sel_lines,
             "", "| cell | momentum | NLK | NBK | no motion | params (mom / NLK / NBK) | train s (mom / NLK / NBK) "
             "| best epoch (mom / NLK / NBK) | winner |", "|---|---|---|---|---|---|---|---|---|"]
    wins = beat_hold = 0
    rows = rows_a + rows_b
    for r in rows:
        errs = {k: r[k]["err"] for k in MODELS}
        winner = min(errs, key=errs.get)
        wins += winner == "momentum"
        beat_hold += errs["momentum"] < r["hold"]["err"]
        lines.append(f"| {r['cell']} | {errs['momentum']:.4f} | {errs['nlk']:.4f} | {errs['nbk']:.4f} | "
                     f"{r['hold']['err']:.4f} | {' / '.join(str(r[k]['params']) for k in MODELS)} | "
                     f"{' / '.join('%.0f' % r[k]['seconds'] for k in MODELS)} | "
                     f"{' / '.join('%d of %d' % (r[k]['epoch'], r[k]['epochs_run']) for k in MODELS)} | {winner} |")
    lines += ["", f"momentum beats 'no motion' in {beat_hold} of {len(rows)} cells.", "",
              "Headline metric over shorter spans of the horizon (momentum / NLK / NBK / no motion):", "",
              "| cell | " + " | ".join(f"steps 1..{f:g} H" for f in PREFIXES) + " |", "|---|" + "---|" * len(PREFIXES)]
    for r in rows:
        lines.append(f"| {r['cell']} | " + " | ".join(
            " / ".join(f"{r[k]['errs']['at'][f]:.3f}" for k in (*MODELS, "hold")) for f in PREFIXES) + " |")
    lines += why_lines(dev)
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
    axes[0].scatter(x, [r["hold"]["err"] for r in rows_a], marker="_", s=900, color="k", zorder=3, label="no motion")
    axes[0].set_xticks(x, [r["cell"] for r in rows_a])
    vals = [r[k]["err"] for r in rows_a for k in (*MODELS, "hold")]
    if max(vals) > 20 * min(vals):  # a diverging model is orders above the rest
        axes[0].set_yscale("log")
    axes[0].set_ylabel("test RMSE (kinetic metric)")
    axes[0].set_title("(a) by robot")
    axes[0].legend()
    if rows_b:
        ks = [int(r["cell"].split("=")[1]) for r in rows_b]
        for k in MODELS:
            axes[1].plot(ks, [r[k]["err"] for r in rows_b], "o-", label=k)
        axes[1].plot(ks, [r["hold"]["err"] for r in rows_b], "k--", label="no motion")
        vals = [r[k]["err"] for r in rows_b for k in (*MODELS, "hold")]
        if max(vals) > 20 * min(vals):
            axes[1].set_yscale("log")
        axes[1].set_xlabel("training trajectories (4R)")
        axes[1].set_title("(b) by data size")
        axes[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
