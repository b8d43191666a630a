"""``hil collect`` and ``hil train``: the Koopman data and training commands.

Kept out of harness/cli.py so that file only registers them. Training imports
torch (the ``train`` extra), lazily: the rest of ``hil`` works without it.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Iterator
from pathlib import Path

from harness.contract.errors import CHECK_FAILED, NOT_MADE, PASSED, CollectError, ConfigError, HilError, ModelError
from harness.contract.robot_file import ROBOT_ARGUMENT


def _say(s: str) -> None:
    print(s, file=sys.stderr, flush=True)


@contextlib.contextmanager
def value_errors_as(error: type[HilError]) -> Iterator[None]:
    """A plain ValueError inside (an unknown robot, a bad option value) becomes ``error``, a user error with
    its message (exit 2); the HilErrors pass as they are."""
    try:
        yield
    except HilError:
        raise
    except ValueError as exc:
        raise error(str(exc)) from None


def _cmd_collect(args: argparse.Namespace) -> int:
    from harness.run.collect import collect

    if (args.trajectories is None) == (args.indices is None):
        raise CollectError("give --trajectories K or --indices I,J,... (one of them)")
    with value_errors_as(CollectError):
        man = collect(args.robot, args.trajectories or 0, args.kind, args.out, jobs=args.jobs, seed=args.seed,
                      steps=args.steps, rate_hz=args.rate, excitation=args.excitation, say=_say,
                      indices=args.indices)
    print(f"{len(man.trajectories)} trajectories of {man.robot} ({man.kind}) in {args.out}")
    return PASSED


def _indices(text: str) -> list[int]:
    try:
        out = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected whole numbers separated by commas") from None
    if not out or min(out) < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected at least one index, none negative")
    return out


def _optional_float(text: str) -> float | str:
    return "none" if text.lower() == "none" else float(text)


def _cmd_train_kgp(args: argparse.Namespace) -> int:
    """KGP: a sparse GP of an NLK model's one-step residual, on that model's training runs (kgp_train)."""
    if args.koopman is None:
        raise ModelError("--model kgp needs --koopman NLK_MODEL: the explicit-state model whose residual the GP learns")
    try:
        from controller.koopman.kgp_train import GpTrainConfig, train_kgp
    except ImportError as exc:
        return training_unavailable(exc, "torch and gpytorch")
    given = {"inducing": args.inducing, "fit_points": args.gp_points, "iters": args.gp_iters, "threads": args.threads,
             "inputs": args.gp_inputs}
    cfg = GpTrainConfig(seed=args.seed, **{k: v for k, v in given.items() if v is not None})
    _, gp = train_kgp(args.data, args.koopman, args.out, cfg, say=_say)
    print(f"kgp: {gp.M} inducing inputs, {gp.meta['conditioned_on']} training pairs, "
          f"{gp.meta['fit_seconds']:.1f} s -> {args.out}")
    return PASSED


def training_unavailable(exc: ImportError, what: str = "torch") -> int:
    """What a training command says when its extra is not installed."""
    print(f"error: training needs {what} ({exc}); install it with: pip install -e '.[train]'", file=sys.stderr)
    return NOT_MADE


def _cmd_train(args: argparse.Namespace) -> int:
    if args.model == "kgp":
        return _cmd_train_kgp(args)
    try:
        from controller.koopman.fitness import format_fitness
        from controller.koopman.train import TrainConfig, train_from_folder
    except ImportError as exc:
        return training_unavailable(exc)
    cfg = train_config(args, TrainConfig)
    with value_errors_as(ModelError):
        res = train_from_folder(args.data, args.model, args.out, cfg, passive=args.passive,
                                val_fraction=args.val_fraction, test_fraction=args.test_fraction, say=_say)
    print(f"{args.model}: best validation loss {res.best_val:.4g} at epoch {res.best_epoch}, "
          f"{res.params} parameters, {res.seconds:.1f} s -> {args.out}")
    model = res.model
    if args.gain == "scheduled":
        from controller.koopman.model import save_model

        model = _with_gain(model, "scheduled", args)
        save_model(model, args.out)
    if args.no_fitness or args.passive:  # a passive model has no input gain to judge
        return PASSED
    fitness = choose_gain(model, res.test, args.out, fallback=args.gain == "auto")
    print(format_fitness(fitness))
    return PASSED if fitness.fit else CHECK_FAILED


def _with_gain(model, gain: str, args: argparse.Namespace):
    try:
        return model.with_gain(gain, gain_asked=args.gain)
    except ValueError as exc:
        raise ConfigError(f"--gain {gain}: {exc}") from None


def choose_gain(model, held_out, model_path: Path, fallback: bool):
    """The fitness of the trained model and, when ``fallback`` and the paper's constant gain is unfit, of the
    same model with the pose-scheduled gain (controller.koopman.model), which is kept in ``model_path`` (the
    constant one's report inside its own, as ``fallback_from``) if it is fit, or if neither is but the constant
    one's gain was out of its band (nothing to track with) or it tracked worse."""
    from controller.koopman.fitness import assess, format_fitness, gain_unfit
    from controller.koopman.model import save_model
    from harness.model.dynamics import pin_robot
    from harness.model.robots import load_robot

    can_fall_back = fallback and model.state == "momentum" and not model.scheduled
    first = assess(model, held_out, pin_robot(load_robot(held_out.robot)))
    # a gain out of its band is unfit whatever the loop does: its closed-loop run is left to the fallback
    first = model_fitness(model, held_out, model_path, say=_say, closed_loop=not (can_fall_back and gain_unfit(first)),
                          fitness=first)
    if first.fit or not can_fall_back:
        return first
    _say("the paper's constant input gain is unfit:\n" + format_fitness(first)
         + "\ntrying the same model with the pose-scheduled gain (q rows dt M(q)^-1 at the pose)")
    alt = model.with_gain("scheduled", gain_asked="auto", gain_fallback_from=first.reasons)
    save_model(alt, model_path)
    second = model_fitness(alt, held_out, model_path, say=_say)
    second.fallback_from = first.as_dict()
    if not second.fit and not _tracks_better(second, first):  # the paper's model stays, with both reports
        _say("the scheduled gain is unfit too, and tracks no better:\n" + format_fitness(second)
             + "\nkeeping the constant-gain model")
        save_model(model, model_path)
        first.fallback_from = {"tried": second.as_dict()}
        _write_report(first, model_path)
        return first
    _write_report(second, model_path)
    return second


def _tracks_better(f, than) -> bool:
    """Whether report ``f``'s closed loop beat ``than``'s (which may have none: a gain out of its band)."""
    from controller.koopman.fitness import gain_unfit

    mine = (f.closed_loop or {}).get("ee_rmse_m", float("inf"))
    theirs = (than.closed_loop or {}).get("ee_rmse_m", float("inf"))
    return mine < theirs or (gain_unfit(than) and mine < float("inf"))


def _write_report(fitness, model_path: Path) -> None:
    import json

    Path(model_path).with_suffix(".fitness.json").write_text(json.dumps(fitness.as_dict(), indent=2) + "\n")


TRAIN_OPTIONS = ("epochs", "lifted", "hidden", "horizon", "lr", "patience", "threads", "batch", "loss_weight",
                 "lr_min", "lstsq", "gain_prior")


def train_config(args: argparse.Namespace, config_cls):
    """The TrainConfig the training options on the command line give (an option left out keeps its default)."""
    given = {k: getattr(args, k) for k in TRAIN_OPTIONS}
    return config_cls(seed=args.seed, **{k: (None if v == "none" and k == "lr_min" else v)
                                         for k, v in given.items() if v is not None})


def add_train_options(t: argparse.ArgumentParser) -> None:
    """The training options ``hil train`` and ``hil active`` share (TrainConfig's fields)."""
    # defaults: TrainConfig's (controller.koopman.train), shown in --help; an option left out is not passed
    t.add_argument("--epochs", type=int, help="default 200")
    t.add_argument("--lifted", type=int, help="encoder outputs P (lifted size N = n + P; default 32)")
    t.add_argument("--hidden", type=int, help="default 64")
    t.add_argument("--horizon", type=int, help="rollout steps in the loss (default 10)")
    t.add_argument("--lr", type=float, help="default 1e-3")
    t.add_argument("--patience", type=int, help="epochs without validation gain before stopping (default 20)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, help="torch threads (default 1)")
    t.add_argument("--batch", type=int, help="windows per Adam step (default 64)")
    t.add_argument("--loss-weight", choices=["state", "delta"],
                   help="state errors divided by each coordinate's std (state) or, in addition, weighted by "
                   "std/std-of-per-step-change squared (delta, default: fits q well at high rates)")
    t.add_argument("--lr-min", type=_optional_float, metavar="LR|none",
                   help="cosine-decay the learning rate to this over --epochs (default 1e-5; none: constant)")
    t.add_argument("--lstsq", choices=["none", "init", "final", "both"],
                   help="least-squares (EDMD) A given the encoder: before training (init, default), after it "
                   "(kept if validation improves), both, or none")
    t.add_argument("--gain-prior", choices=["auto", "none", "mean-inertia"],
                   help="fix the input-to-motion gain (momentum: A's q<-p block; NLK: B's dq rows) to "
                   "dt * mean M(q)^-1 over the training states instead of learning it (auto, default: "
                   "mean-inertia for momentum and NLK, none for NBK)")


FITNESS_PATH_C = "3%"  # of the arm's reach: 3.3 cm on the panda, 1.4 cm on the SO-101
# one whole loop of the figure: the 5 s run at c 0.03 m had called the UR10's constant model fit at 8.9 mm; the
# whole loop at 3 % of its reach is 11.6 mm
FITNESS_RUN_S = 10.0


def model_fitness(model, held_out, model_path: Path, say=lambda s: None, closed_loop: bool = True, fitness=None):
    """The fitness report of a trained model (controller.koopman.fitness) on its held-out runs (a Dataset;
    ``fitness``: their figures when already assessed), with a closed-loop run of one whole loop of the
    figure (unless not ``closed_loop``) against the arm's bar (controller.koopman.fitness.closed_loop_bar);
    written beside the model as MODEL.fitness.json, the run under MODEL.fitness/."""
    import json

    import yaml

    from controller.koopman.fitness import assess, closed_loop_bar, judge_closed_loop
    from harness.model.ik import arm_reach
    from harness.model.dynamics import pin_robot
    from harness.model.robots import load_robot
    from harness.run.runner import run_scenario

    say(f"fitness: {len(held_out.trajectories)} held-out trajectories"
        f"{f', then a {FITNESS_RUN_S:g} s closed-loop run' if closed_loop and not model.bilinear else ''}")
    pr = pin_robot(load_robot(held_out.robot))
    if fitness is None:
        fitness = assess(model, held_out, pr)
    bar = closed_loop_bar(arm_reach(pr)[1])
    report = Path(model_path).with_suffix(".fitness.json")
    if model.bilinear or not closed_loop:  # no closed loop to run
        report.write_text(json.dumps(fitness.as_dict(), indent=2) + "\n")
        return fitness
    folder = Path(model_path).with_suffix(".fitness")
    folder.mkdir(parents=True, exist_ok=True)
    scenario = {
        "name": "fitness", "description": f"closed-loop fitness of {Path(model_path).name}, default settings",
        "robot": held_out.robot, "duration_s": FITNESS_RUN_S, "control_rate_hz": round(1.0 / model.dt, 9),
        "controller": {"kind": "koopman_mpc", "model": str(Path(model_path).resolve())},
        "path": {"kind": "hypotrochoid", "c": FITNESS_PATH_C, "period_s": 10.0, "plane": "xy"},
        "checks": {"ee_rmse_max_m": bar},
    }
    path = folder / "fitness.yaml"
    path.write_text(yaml.safe_dump(scenario, sort_keys=False))
    try:
        run = run_scenario(path, out=folder / "runs")
    except HilError as exc:
        fitness.closed_loop = {"error": str(exc)}
    else:
        failed = [c.name for c in run.checks if not c.passed and c.name != "ee_rmse"] + run.problems
        judge_closed_loop(fitness, float(run.metrics.get("ee_rmse_m", float("nan"))), failed, str(run.run_dir), bar)
    report.write_text(json.dumps(fitness.as_dict(), indent=2) + "\n")
    return fitness


def add_koopman_commands(sub) -> None:
    c = sub.add_parser("collect", help="record training trajectories (excitation or passive runs)",
                       description="Run K excitation scenarios (actuated: random smooth torques around a PD pull; "
                       "passive: zero torque from random states) through plant and controller processes and keep "
                       "their MCAP logs under OUT.")
    c.add_argument("--robot", required=True, help=ROBOT_ARGUMENT)
    c.add_argument("--trajectories", type=int, metavar="K", help="trajectories 0..K-1")
    c.add_argument("--indices", type=_indices, metavar="I,J,...",
                   help="instead of --trajectories: exactly these trajectories (each still depends on (seed, i) only); "
                   "the folder keeps the ones it holds")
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
    t.add_argument("--model", choices=["momentum", "nlk", "nbk", "kgp"], required=True,
                   help="kgp: a sparse GP of --koopman's one-step residual, added to that model's file")
    t.add_argument("--koopman", type=Path, metavar="NLK_MODEL", help="kgp: the explicit-state model (trained on DATA)")
    t.add_argument("--inducing", type=int, help="kgp: inducing inputs M (default 256)")
    t.add_argument("--gp-points", type=int, help="kgp: training pairs the SGPR bound is fitted on (default 4000)")
    t.add_argument("--gp-iters", type=int, help="kgp: Adam iterations on the SGPR bound (default 300)")
    t.add_argument("--gp-inputs", choices=["x", "xu"], help="kgp: the GP's inputs, the state (x, default) or state "
                   "and torque (xu)")
    t.add_argument("--passive", action="store_true", help="momentum only: learn A from passive data, z+ = A z")
    t.add_argument("--out", type=Path, required=True, metavar="MODEL")
    add_train_options(t)
    t.add_argument("--gain", choices=["auto", "constant", "scheduled"], default="auto",
                   help="momentum: the input-to-motion gain the MPC plans with: the paper's constant A (constant), "
                   "dt M(q)^-1 at the pose (scheduled), or the constant one unless its fitness report says unfit, "
                   "then the scheduled one if that is fit (auto, default)")
    t.add_argument("--no-fitness", action="store_true", help="skip the fitness report (and its closed-loop run)")
    t.add_argument("--val-fraction", type=float, default=0.15)
    t.add_argument("--test-fraction", type=float, default=0.15)
    t.set_defaults(fn=_cmd_train)
