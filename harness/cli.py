"""The ``hil`` command."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

EPILOG = """examples:
  hil run scenarios/default.yaml                 3R arm, hypotrochoid, lockstep on the MuJoCo plant
  hil run scenarios/default_d2.yaml --clock realtime --seed 3
  hil info runs/default-20261212-101500/run.mcap
  hil recover broken.mcap fixed.mcap
  hil suite scenarios/nightly.yaml --jobs 2 --baseline scenarios/nightly.baseline.json
  hil check runs/default-20261212-101500/run.mcap --rules rules.yaml
  hil replay runs/default-20261212-101500/run.mcap --speed 2 --port 7450
  hil audit runs/default-20261212-101500/run.mcap
  hil collect --robot serial_3r --trajectories 100 --kind actuated --jobs 2 --out data/3r
  hil train --data data/3r --model momentum --out models/3r_momentum.npz
"""


def _cmd_run(args: argparse.Namespace) -> int:
    from harness.paths import PathError
    from harness.runner import RunError, run_scenario
    from harness.scenario import ScenarioError
    from harness.summary import format_summary

    try:
        result = run_scenario(args.scenario, plant=args.plant, clock=args.clock, seed=args.seed, out=args.out,
                              zenoh_config=args.zenoh_config, say=lambda s: print(s, file=sys.stderr),
                              robot_ip=args.robot_ip)
    except (ScenarioError, PathError, RunError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_summary(result))
    return 0 if result.passed else 1


def _cmd_info(args: argparse.Namespace) -> int:
    from harness.info import describe
    from harness.runlog import LogError

    try:
        print(describe(args.log))
    except LogError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


def _cmd_recover(args: argparse.Namespace) -> int:
    from harness.recover import recover

    dst = args.out or args.log.with_name(args.log.stem + ".recovered.mcap")
    try:
        summary = recover(args.log, dst)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(summary)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hil", description="Hardware-in-the-loop harness: run scenarios against a "
                                "MuJoCo plant or a real FR3 over Zenoh, record MCAP logs, read them back.",
                                epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("run", help="run one scenario and print its summary",
                       description="Run a scenario: start plant and controller processes, record run.mcap, "
                       "score it. Exits 1 when a check of the scenario fails, 2 when the run could not be made.")
    r.add_argument("scenario", type=Path, help="scenario YAML file")
    r.add_argument("--plant", choices=["sim", "fr3"], help="override the scenario's plant")
    r.add_argument("--clock", choices=["lockstep", "realtime"], help="override the scenario's clock")
    r.add_argument("--seed", type=int, help="override the scenario's seed")
    r.add_argument("--out", type=Path, default=Path("runs"), help="folder for run folders (default: runs)")
    r.add_argument("--zenoh-config", help="zenoh config file for every process (default: $HIL_ZENOH_CONFIG, else loopback)")
    r.add_argument("--robot-ip", help="plant fr3: the FR3's (or franka-sim's) address, passed to python -m fr3_bridge")
    r.set_defaults(fn=_cmd_run)

    i = sub.add_parser("info", help="summarise a run log", description="Channels, counts, duration, metadata, metrics.")
    i.add_argument("log", type=Path)
    i.set_defaults(fn=_cmd_info)

    v = sub.add_parser("recover", help="rewrite a truncated log as a valid one",
                       description="Keep every complete record of a log whose writer died (no footer, cut chunk).")
    v.add_argument("log", type=Path)
    v.add_argument("out", type=Path, nargs="?", help="output file (default: LOG.recovered.mcap)")
    v.set_defaults(fn=_cmd_recover)

    from harness.cli_koopman import add_koopman_commands  # hil collect, hil train

    add_koopman_commands(sub)
    from harness.cli_tools import add_commands  # suite, check, replay, audit

    add_commands(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.fn(args)


if __name__ == "__main__":
    sys.exit(main())
