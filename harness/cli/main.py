"""The ``hil`` command."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import traceback
from pathlib import Path

from harness.contract import vocabulary as vocab
from harness.contract.plants import PLANTS
from harness.contract.errors import (
    CHECK_FAILED,
    NOT_MADE,
    PASSED,
    ConfigError,
    HilError,
    Interrupted,
    LogError,
    exit_status,
)
from harness.contract.robot_file import ROBOT_ARGUMENT
from harness.contract.vocabulary import Clock

EPILOG = """examples:
  hil run scenarios/default.yaml                 3R arm, hypotrochoid, lockstep on the MuJoCo plant
  hil run scenarios/default_d2.yaml --clock realtime --seed 3
  hil info runs/default-20261212-101500/run.mcap
  hil recover broken.mcap fixed.mcap
  hil suite scenarios/nightly.yaml --jobs 2 --baseline scenarios/nightly.baseline.json
  hil search scenarios/computed_torque.yaml --vary jitter.command_latency.constant_ms=0:60 --budget 16
  hil check runs/default-20261212-101500/run.mcap --rules rules.yaml
  hil replay runs/default-20261212-101500/run.mcap --speed 2 --port 7450
  hil audit runs/default-20261212-101500/run.mcap
  hil compare runs/fr3-sim/run.mcap runs/fr3-arm/run.mcap
  hil collect --robot serial_3r --trajectories 100 --kind actuated --jobs 2 --out data/3r
  hil train --data data/3r --model momentum --out models/3r_momentum.npz
"""


def _cmd_run(args: argparse.Namespace) -> int:
    from harness.contract.scenario import declared_expectation
    from harness.contract.scenario import MAX_REPEAT
    from harness.contract.scenario import declared_repeat as repeats
    from harness.present.summary import format_summary
    from harness.run.runner import run_scenario
    from harness.run.signals import stop_on_signals

    if args.repeat is not None and not 1 <= args.repeat <= MAX_REPEAT:
        raise ConfigError(f"--repeat {args.repeat}: the number of runs must be 1 to {MAX_REPEAT}")
    with stop_on_signals() as stop:
        try:
            options = dict(plant=args.plant, clock=args.clock, seed=args.seed, out=args.out,
                           zenoh_config=args.zenoh_config, say=lambda s: print(s, file=sys.stderr),
                           robot_ip=args.robot_ip, interrupt=stop.event, sign_key=args.sign_key,
                           live=_live_address(args.live))
            if args.repeat is not None or repeats(args.scenario) > 1:
                return _run_repeated(args, options, stop)
            result = run_scenario(args.scenario, **options)
        except Interrupted as exc:
            raise Interrupted(str(exc), stop.signum or signal.SIGINT) from None
        except HilError as exc:
            if declared_expectation(args.scenario) != "error":
                raise
            print(f"PASS  refused, as the scenario expects (expect: error): {exc}")
            return PASSED
    print(format_summary(result))
    return _run_status(result, stop)


def _run_status(result, stop) -> int:
    """A run's (or a repeated run's) exit status: interrupted, passed, the harness's error, or a failure."""
    if result.outcome == vocab.INTERRUPTED:
        return stop.exit_status
    if result.passed:
        return PASSED
    return NOT_MADE if result.verdict == "error" else CHECK_FAILED


def _live_address(text: str | None) -> tuple[str, int] | None:
    if text is None:
        return None
    from harness.present.live import parse_address  # the Foxglove SDK only for a run that is watched

    return parse_address(text)


def _run_repeated(args: argparse.Namespace, options: dict, stop) -> int:
    """``--repeat N`` or a scenario's ``repeat``: N runs, the pass rate and its interval (harness.run.repeat)."""
    from harness.present.summary import format_repeat
    from harness.run.repeat import run_repeated

    res = run_repeated(args.scenario, repeat=args.repeat, **options)
    print(format_repeat(res))
    return _run_status(res, stop)


def _cmd_info(args: argparse.Namespace) -> int:
    if (args.log is None) == (args.robot is None):
        raise ConfigError("hil info takes a run log, a model file or --robot ROBOT (one of them)")
    if args.log is not None and args.log.suffix == ".npz":
        from controller.koopman.describe import describe_model

        print(describe_model(args.log))
        return PASSED
    if args.robot is not None:
        from harness.model.robots import load_robot
        from harness.model.robots.describe import describe_robot

        print(describe_robot(load_robot(args.robot)))
        return PASSED
    from harness.log.info import describe

    d = describe(args.log)
    print(d.text)
    return PASSED if d.damage is None else NOT_MADE


def _cmd_recover(args: argparse.Namespace) -> int:
    from harness.log.recover import recover

    dst = args.out or args.log.with_name(args.log.stem + ".recovered.mcap")
    try:
        summary = recover(args.log, dst)
    except (OSError, ValueError) as exc:
        raise LogError(str(exc)) from None
    print(summary)
    return PASSED


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hil", description="Hardware-in-the-loop harness: run scenarios against a "
                                "MuJoCo plant or a real FR3 over Zenoh, record MCAP logs, read them back.",
                                epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("run", help="run one scenario and print its summary",
                       description="Run a scenario: start plant and controller processes, record run.mcap, "
                       "score it. Exits 1 when a check of the scenario fails, 2 when the run could not be made.")
    r.add_argument("scenario", type=Path, help="scenario YAML file")
    r.add_argument("--plant", choices=sorted(PLANTS), help="override the scenario's plant")
    r.add_argument("--clock", choices=[c.value for c in Clock], help="override the scenario's clock")
    r.add_argument("--seed", type=int, help="override the scenario's seed")
    r.add_argument("--out", type=Path, default=Path("runs"), help="folder for run folders (default: runs)")
    r.add_argument("--zenoh-config", action="append", metavar="[NODE=]FILE",
                   help="zenoh config file for every process (default: $HIL_ZENOH_CONFIG, else loopback), or "
                   "NODE=FILE for one of runner, plant, controller (repeat it; a bare FILE is then the default for the "
                   "nodes not named), e.g. one certificate each over mutual TLS: fr3_bridge/zenoh/")
    r.add_argument("--robot-ip", help="plant fr3: the FR3's (or franka-sim's) address, passed to python -m fr3_bridge")
    r.add_argument("--sign-key", type=Path, help="sign the sealed log with this Ed25519 key (hil keygen; default: "
                   "$HIL_SIGN_KEY, else unsigned)")
    r.add_argument("--live", nargs="?", const="", metavar="HOST:PORT",
                   help="show the run in Foxglove as it happens: a WebSocket server on HOST:PORT (default "
                   "127.0.0.1:8765; layout docs/foxglove/hil.json)")
    r.add_argument("--repeat", type=int, metavar="N", help="run it N times (default: the scenario's repeat): the "
                   "pass rate with its 95 %% interval, each metric's median and range; PASS at min_pass_rate")
    r.set_defaults(fn=_cmd_run)

    i = sub.add_parser("info", help="summarise a run log or a model file, or what the harness reads of an arm",
                       description="A run log: channels, counts, duration, metadata, metrics. A model file (.npz, "
                       "from hil train): its kind, input gain (constant or scheduled, and why), rate, sizes and "
                       "fitness. --robot: the joints, "
                       "limits, home pose and end effector the harness reads from a built-in arm or a URDF/MJCF file, "
                       "and what it left out.")
    i.add_argument("log", type=Path, nargs="?", help="a run log (.mcap) or a model file (.npz)")
    i.add_argument("--robot", help=ROBOT_ARGUMENT)
    i.set_defaults(fn=_cmd_info)

    v = sub.add_parser("recover", help="rewrite a truncated log as a valid one",
                       description="Keep every complete record of a log whose writer died (no footer, cut chunk).")
    v.add_argument("log", type=Path)
    v.add_argument("out", type=Path, nargs="?", help="output file (default: LOG.recovered.mcap)")
    v.set_defaults(fn=_cmd_recover)

    from harness.cli.koopman import add_koopman_commands  # hil collect, hil train

    add_koopman_commands(sub)
    from harness.cli.active import add_active_command  # hil active (RAL's model)

    add_active_command(sub)
    from harness.cli.calibrate import add_calibrate_command  # hil calibrate (the sim fitted to an arm's logs)

    add_calibrate_command(sub)
    from harness.cli.tools import add_commands  # suite, check, replay, audit

    add_commands(sub)
    from harness.cli.compare import add_compare_command  # hil compare (two runs; a replay through the sim)

    add_compare_command(sub)
    return p


CALLBACK_WAIT_S = 1.0  # at exit: how long Zenoh's callback threads get to end (a closed session's: a few ms)


def main(argv: list[str] | None = None) -> int:
    """Every subcommand's exit status: 0 passed, 1 a check failed, 2 not made (harness.contract.errors).
    ``argv`` None: the process's own command line, and the process ends here (``leave``)."""
    status = run_command(argv)
    if argv is None:
        leave(status)
    return status


def leave(status: int) -> None:
    """End the ``hil`` process without finalizing under a live Zenoh callback thread (one that wakes then
    aborts the process: harness.transport.session.callbacks_ended). They end on their own once their
    sessions are closed; one still alive after CALLBACK_WAIT_S belongs to a session nobody closed, and the
    process leaves without the interpreter's finalization (its output is flushed, its files are closed)."""
    if "zenoh" not in sys.modules:
        return
    from harness.transport.session import callbacks_ended

    if not callbacks_ended(CALLBACK_WAIT_S):
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):  # a closed or broken pipe: nothing more to say on it
                pass
        os._exit(status)


def run_command(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.fn(args)
    except BrokenPipeError:  # `hil info LOG | head`: the reader left; not our error, and not worth a traceback
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 128 + signal.SIGPIPE
    except HilError as exc:  # the user's error, explained: no traceback
        print(f"error: {exc}", file=sys.stderr)
        return exit_status(exc)
    except Exception as exc:  # a bug: its traceback, and "could not be made" rather than Python's 1 ("a check failed")
        traceback.print_exc()
        return exit_status(exc)


if __name__ == "__main__":
    sys.exit(main())
