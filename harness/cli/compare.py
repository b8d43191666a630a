"""``hil compare``: two runs of one scenario side by side, or an arm's log replayed open loop through the sim."""

from __future__ import annotations

import argparse
import textwrap
import time
from pathlib import Path

from harness.contract.errors import CHECK_FAILED, PASSED, ConfigError


def _out_dir(args: argparse.Namespace, what: str) -> Path:
    if args.out is not None:
        if args.out.exists() and not args.out.is_dir():
            raise ConfigError(f"--out {args.out}: is a file, not a folder")
        return args.out
    return Path("runs") / f"{what}-{time.strftime('%Y%m%d-%H%M%S')}"


def _cmd_compare(args: argparse.Namespace) -> int:
    from harness.log.reader import read_log

    if args.replay is not None:
        if args.logs:
            raise ConfigError("hil compare --replay ARM.mcap takes no other logs (two logs: hil compare A.mcap B.mcap)")
        return _replay(args, read_log(args.replay))
    if len(args.logs) != 2:
        raise ConfigError(f"hil compare takes two logs (A.mcap B.mcap), or --replay ARM.mcap; got {len(args.logs)}")
    if args.robot is not None:
        raise ConfigError("--robot is for --replay (each log of a comparison brings its own robot)")
    from harness.evaluate.compare import compare_logs
    from harness.present.compare import format_comparison, plot_comparison

    a, b = (read_log(p) for p in args.logs)
    c = compare_logs(a, b)  # every refusal before anything is written
    out = plot_comparison(c, _out_dir(args, "compare") / "compare.svg")
    print(format_comparison(c, out))
    return PASSED if c.agree else CHECK_FAILED


def _replay(args: argparse.Namespace, log) -> int:
    from harness.evaluate.compare import log_robot, replay_errors
    from harness.model.robots import load_robot
    from harness.present.compare import format_replay, plot_replay

    own = log_robot(log)  # a log without its scenario or states is refused before any model loads
    models = []
    if args.robot is not None:
        robot = load_robot(args.robot)
        models.append((f"--robot {args.robot} ({robot.name})", robot))
    if args.robot is None or robot.model_path != own.model_path:  # the uncalibrated model beside it
        models.append((f"the log's own robot ({own.name})", own))
    results = [(label, replay_errors(log, robot)) for label, robot in models]
    out = plot_replay(log.path, results, _out_dir(args, "replay") / "replay.svg")
    print(format_replay(log.path, results, out))
    return PASSED


def _paragraphs(*texts: str) -> str:
    return "\n\n".join(textwrap.fill(t, 100) for t in texts)  # the epilog's examples keep their lines


def add_compare_command(sub) -> None:
    c = sub.add_parser(
        "compare", help="two runs of one scenario side by side (sim and arm, two arms, two commits), or an arm's log "
        "replayed through the sim",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=_paragraphs("A.mcap B.mcap: aligned by state number, per-joint q, dq and torque differences (RMS, max, the "
        "joint and time of the max), the end effector's difference, and every check's and criterion's verdict on "
        "both; OUT/compare.svg. Exits 1 when a verdict differs, 0 when all agree, 2 for logs of different scenarios "
        "(path, duration, rate) or robots (joints), or logs that cannot be read.",
        "--replay ARM.mcap [--robot ROBOT]: the arm's applied torques (state_raw when logged, else state effort) "
        "replayed open loop through MuJoCo with ROBOT's model (and the log's own robot beside it) from states along "
        "the log: the joint error at 0.1, 0.5 and 1 s, median and p95 per joint; OUT/replay.svg."),
        epilog="examples:\n"
        "  hil compare runs/fr3-sim/run.mcap runs/fr3-arm/run.mcap --out runs/sim-vs-arm\n"
        "  hil compare --replay runs/fr3-arm/run.mcap --robot fr3_lab.yaml")
    c.add_argument("logs", type=Path, nargs="*", metavar="LOG", help="A.mcap B.mcap")
    c.add_argument("--replay", type=Path, metavar="ARM.mcap", help="replay this log's torques through the sim")
    c.add_argument("--robot", help="--replay: the model to replay through (a built-in name, URDF/MJCF or robot "
                   "mapping .yaml, e.g. a calibrated one); default: the log's own robot")
    c.add_argument("--out", type=Path, help="folder for the SVG (default runs/compare-STAMP or runs/replay-STAMP)")
    c.set_defaults(fn=_cmd_compare)
