"""``hil collect`` and ``hil train``: the Koopman data and training commands.

Kept out of harness/cli.py so that file only registers them. Training imports
torch (the ``train`` extra), lazily: the rest of ``hil`` works without it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from harness.contract.errors import NOT_MADE, PASSED, CollectError, HilError, ModelError


def _say(s: str) -> None:
    print(s, file=sys.stderr, flush=True)


def _cmd_collect(args: argparse.Namespace) -> int:
    from harness.run.collect import collect

    try:
        man = collect(args.robot, args.trajectories, args.kind, args.out, jobs=args.jobs, seed=args.seed,
                      steps=args.steps, rate_hz=args.rate, excitation=args.excitation, say=_say)
    except ValueError as exc:  # an unknown robot
        if isinstance(exc, HilError):
            raise
        raise CollectError(str(exc)) from None
    print(f"{len(man.trajectories)} trajectories of {man.robot} ({man.kind}) in {args.out}")
    return PASSED


def _cmd_train(args: argparse.Namespace) -> int:
    try:
        from controller.koopman.train import TrainConfig, train_from_folder
    except ImportError as exc:
        print(f"error: training needs torch ({exc}); install it with: pip install -e '.[train]'", file=sys.stderr)
        return NOT_MADE
    cfg = TrainConfig(epochs=args.epochs, lifted=args.lifted, hidden=args.hidden, horizon=args.horizon,
                      lr=args.lr, seed=args.seed, patience=args.patience, threads=args.threads,
                      loss_weight=args.loss_weight, lr_min=args.lr_min, lstsq=args.lstsq, gain_prior=args.gain_prior,
                      **({"batch": args.batch} if args.batch is not None else {}))
    try:
        res = train_from_folder(args.data, args.model, args.out, cfg, passive=args.passive,
                                val_fraction=args.val_fraction, test_fraction=args.test_fraction, say=_say)
    except ValueError as exc:  # a bad option value (DatasetError and ModelFileError are HilErrors)
        if isinstance(exc, HilError):
            raise
        raise ModelError(str(exc)) from None
    print(f"{args.model}: best validation loss {res.best_val:.4g} at epoch {res.best_epoch}, "
          f"{res.params} parameters, {res.seconds:.1f} s -> {args.out}")
    return PASSED


def add_koopman_commands(sub) -> None:
    c = sub.add_parser("collect", help="record training trajectories (excitation or passive runs)",
                       description="Run K excitation scenarios (actuated: random smooth torques around a PD pull; "
                       "passive: zero torque from random states) through plant and controller processes and keep "
                       "their MCAP logs under OUT.")
    c.add_argument("--robot", required=True)
    c.add_argument("--trajectories", type=int, required=True, metavar="K")
    c.add_argument("--kind", choices=["actuated", "passive"], default="actuated")
    c.add_argument("--jobs", type=int, default=1, metavar="J", help="runs in parallel (default 1)")
    c.add_argument("--out", type=Path, required=True, metavar="DIR")
    c.add_argument("--seed", type=int, default=0, help="data seed: trajectory i depends on (seed, i) only")
    c.add_argument("--steps", type=int, default=1000, metavar="N", help="control steps per trajectory (default 1000)")
    c.add_argument("--rate", type=float, default=100.0, help="control rate, Hz (default 100)")
    c.add_argument("--excitation", choices=["computed_torque", "torque_noise"], default="computed_torque",
                   help="actuated data: torques around a computed-torque PD pull (default; the committed controller "
                        "models use it) or torque noise around a fixed-inertia pull, which tracks g(q) and M(q) far "
                        "less (the prediction benchmark's data: with computed torque u is a function of the state, "
                        "which a learned B can exploit and the momentum model's known B cannot)")
    c.set_defaults(fn=_cmd_collect)

    t = sub.add_parser("train", help="train a Koopman model (momentum, NLK or NBK) on collected data",
                       description="Split DATA by trajectory (train/validation/test), train with early stopping on "
                       "validation and write a numpy model file (.npz) the controller loads without torch.")
    t.add_argument("--data", type=Path, required=True, metavar="DIR")
    t.add_argument("--model", choices=["momentum", "nlk", "nbk"], required=True)
    t.add_argument("--passive", action="store_true", help="momentum only: learn A from passive data, z+ = A z")
    t.add_argument("--out", type=Path, required=True, metavar="MODEL")
    t.add_argument("--epochs", type=int, default=200)
    t.add_argument("--lifted", type=int, default=32, help="encoder outputs P (lifted size N = n + P)")
    t.add_argument("--hidden", type=int, default=64)
    t.add_argument("--horizon", type=int, default=10, help="rollout steps in the loss")
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--patience", type=int, default=20, help="epochs without validation gain before stopping")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    t.add_argument("--batch", type=int, default=None, help="windows per Adam step (default: TrainConfig's, 64)")
    t.add_argument("--loss-weight", choices=["state", "delta"], default="state",
                   help="state errors divided by each coordinate's std (state, default) or, in addition, "
                   "weighted by std/std-of-per-step-change squared (delta: fits q well at high rates)")
    t.add_argument("--lr-min", type=float, default=None,
                   help="cosine-decay the learning rate to this over --epochs (default: constant)")
    t.add_argument("--lstsq", choices=["none", "init", "final", "both"], default="none",
                   help="least-squares (EDMD) A given the encoder: before training, after it (kept if "
                   "validation improves), or both")
    t.add_argument("--gain-prior", choices=["none", "mean-inertia"], default="none",
                   help="fix the input-to-motion gain (momentum: A's q<-p block; NLK: B's dq rows) to "
                   "dt * mean M(q)^-1 over the training states instead of learning it (default none)")
    t.add_argument("--val-fraction", type=float, default=0.15)
    t.add_argument("--test-fraction", type=float, default=0.15)
    t.set_defaults(fn=_cmd_train)
