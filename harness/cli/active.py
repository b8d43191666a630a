"""``hil active``: a Koopman model trained on data chosen by active learning, collected through the real loop.

RAL's model (docs/baselines.md, "## RAL"). Rounds:

1. ``hil collect`` trajectories 0..S-1 (the seed set) into OUT;
2. train an ensemble of E explicit-state (nlk) models on OUT, member e with training seed e (its own
   train/validation split and initialisation), ``--round-epochs`` each;
3. score every candidate of the pool (trajectories 0..POOL-1 of the data seed not yet in OUT) by the
   ensemble's disagreement along it (controller.koopman.active), choose the ``--per-round`` highest;
4. ``hil collect --indices`` those into OUT (the real closed loop, lockstep); repeat 2-4 until OUT holds
   ``--budget`` trajectories;
5. train the final model on all of OUT with the training options given (NLK's, for a fair comparison)
   and write it to MODEL, with the rounds in its metadata (``active_learning``) and in OUT/active.json.

Kept in the CLI layer because it is the one place where the harness (collect) and the controller
(training, scoring) meet.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable

from harness.contract import vocabulary as vocab
from harness.contract.errors import PASSED, CollectError, ModelError

ACTIVE_LOG = "active.json"


def _say(s: str) -> None:
    print(s, file=sys.stderr, flush=True)


def active_learn(robot: str, out: Path, model_out: Path, cfg, *, seed_trajectories: int, per_round: int,
                 budget: int, pool: int, ensemble: int, round_epochs: int, data_seed: int, steps: int,
                 rate_hz: float, jobs: int, say: Callable[[str], None] = _say) -> dict:
    """Run the rounds of the module doc; returns the record written to OUT/active.json."""
    import numpy as np

    from controller.koopman.active import candidate_from_scenario, disagreement, select
    from controller.koopman.dataset import load_folder, split_by_trajectory
    from controller.koopman.train import train_from_folder, train_model
    from harness.log.manifest import Manifest
    from harness.model.dynamics import pin_robot
    from harness.model.robots import load_robot
    from harness.run.collect import collect, trajectory_scenario

    if not (3 <= seed_trajectories <= budget <= pool) or per_round < 1 or ensemble < 2 or round_epochs < 1:
        raise CollectError("need 3 <= --seed-trajectories <= --budget <= --pool, --per-round >= 1, "
                           "--ensemble >= 2 and --round-epochs >= 1")
    out, model_out = Path(out), Path(model_out)
    t0 = time.monotonic()
    record: dict = {"robot": robot, "data_seed": data_seed, "steps": steps, "rate_hz": rate_hz, "pool": pool,
                    "budget": budget, "per_round": per_round, "ensemble": ensemble, "round_epochs": round_epochs,
                    "seed_set": list(range(seed_trajectories)), "rounds": []}

    def gather(indices: list[int]) -> set[int]:
        collect(robot, len(indices), "actuated", out, jobs=jobs, seed=data_seed, steps=steps, rate_hz=rate_hz,
                say=say, indices=indices)
        man = Manifest.load(out)
        return {t.index for t in man.trajectories if t.outcome == vocab.FINISHED}

    def save() -> None:
        record["seconds"] = round(time.monotonic() - t0, 1)
        (out / ACTIVE_LOG).write_text(json.dumps(record, indent=2) + "\n")

    say(f"active: seed set of {seed_trajectories} trajectories")
    have = gather(list(range(seed_trajectories)))
    pr = pin_robot(load_robot(robot))
    rnd = 0
    while len(have) < budget:
        rnd += 1
        ds = load_folder(out)
        members, vals = [], []
        for e in range(ensemble):
            split = split_by_trajectory(len(ds.trajectories), 0.15, 0.15, seed=e)
            member_cfg = replace(cfg, epochs=round_epochs, seed=e)
            res = train_model("nlk", ds.subset(split.train), ds.subset(split.val), member_cfg)
            members.append(res.model)
            vals.append(res.best_val)
            say(f"active round {rnd}: member {e + 1}/{ensemble} on {len(ds.trajectories)} trajectories, "
                f"val {res.best_val:.3e} ({res.seconds:.0f} s)")
        idx = [i for i in range(pool) if i not in have]
        cands = [candidate_from_scenario(i, trajectory_scenario(robot, "actuated", i, data_seed, steps, rate_hz))
                 for i in idx]
        ts = time.monotonic()
        scores = disagreement(members, pr, cands, steps, ds.dt)
        k = min(per_round, budget - len(have))
        chosen = select(scores, idx, k)
        by_index = dict(zip(idx, scores.tolist()))
        finite = np.asarray(scores)[np.isfinite(scores)]
        say(f"active round {rnd}: scored {len(idx)} candidates in {time.monotonic() - ts:.0f} s "
            f"(median {np.median(finite) if finite.size else float('nan'):.3e}); "
            f"collecting {k}: {chosen}")
        have = gather(chosen)
        record["rounds"].append({"round": rnd, "data": len(ds.trajectories), "member_val": vals,
                                 "pool_median": float(np.median(finite)) if finite.size else None,
                                 "chosen": chosen, "chosen_scores": [by_index[i] for i in chosen],
                                 "scores": {str(i): v for i, v in by_index.items()}})
        save()
        say(f"active: {len(have)}/{budget} trajectories after round {rnd}, "
            f"{(time.monotonic() - t0) / 60:.1f} min so far")

    say(f"active: final model on {len(have)} trajectories ({cfg.epochs} epochs)")
    res = train_from_folder(out, "nlk", model_out, cfg, say=say,
                            extra_meta={"active_learning": {k: v for k, v in record.items() if k != "rounds"} |
                                        {"chosen": [c for r in record["rounds"] for c in r["chosen"]]}})
    record["final"] = {"model": str(model_out), "best_val": res.best_val, "best_epoch": res.best_epoch,
                       "trajectories": sorted(have)}
    save()
    return record


def _cmd_active(args: argparse.Namespace) -> int:
    from harness.cli.koopman import train_config, training_unavailable, value_errors_as

    try:
        from controller.koopman.train import TrainConfig
    except ImportError as exc:
        return training_unavailable(exc)
    cfg = train_config(args, TrainConfig)
    with value_errors_as(ModelError):
        rec = active_learn(args.robot, args.out, args.model_out, cfg, seed_trajectories=args.seed_trajectories,
                           per_round=args.per_round, budget=args.budget, pool=args.pool, ensemble=args.ensemble,
                           round_epochs=args.round_epochs, data_seed=args.data_seed, steps=args.steps,
                           rate_hz=args.rate, jobs=args.jobs)
    print(f"{args.model_out}: nlk model on {len(rec['final']['trajectories'])} actively chosen trajectories "
          f"({len(rec['rounds'])} rounds), best validation loss {rec['final']['best_val']:.4g}, "
          f"{rec['seconds'] / 60:.1f} min; rounds in {args.out / ACTIVE_LOG}")
    return PASSED


def add_active_command(sub) -> None:
    from harness.cli.koopman import add_train_options

    a = sub.add_parser("active", help="active learning: choose training trajectories by an ensemble's disagreement, "
                       "collect them through the real loop, train (RAL's model)",
                       description=__doc__.split("\n\n", 1)[1].split("\nKept in", 1)[0],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    a.add_argument("--robot", required=True, help="a built-in arm or a robot file (as hil collect)")
    a.add_argument("--out", type=Path, required=True, metavar="DIR", help="the data folder (a hil collect folder)")
    a.add_argument("--model-out", type=Path, required=True, metavar="MODEL", help="the final model file (.npz)")
    a.add_argument("--seed-trajectories", type=int, default=20, metavar="S", help="trajectories 0..S-1 first (default 20)")
    a.add_argument("--per-round", type=int, default=20, metavar="K", help="trajectories chosen per round (default 20)")
    a.add_argument("--budget", type=int, default=100, metavar="B", help="trajectories in all (default 100)")
    a.add_argument("--pool", type=int, default=300, metavar="P", help="candidates: trajectories 0..P-1 (default 300)")
    a.add_argument("--ensemble", type=int, default=3, metavar="E", help="models that vote (default 3)")
    a.add_argument("--round-epochs", type=int, default=30, metavar="N",
                   help="epochs of each ensemble member per round (default 30; the final model gets --epochs)")
    a.add_argument("--data-seed", type=int, default=1, help="hil collect's --seed: trajectory i depends on it and i")
    a.add_argument("--steps", type=int, default=1000, metavar="N", help="control steps per trajectory (default 1000)")
    a.add_argument("--rate", type=float, default=100.0, help="control rate, Hz (default 100)")
    a.add_argument("--jobs", type=int, default=1, metavar="J", help="collection runs in parallel (default 1)")
    add_train_options(a)  # the final model's (and, but for --epochs and --seed, each member's) training options
    a.set_defaults(fn=_cmd_active)
