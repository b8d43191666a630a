"""``hil calibrate``: the sim plant's dynamics fitted to an arm's own logs (harness.evaluate.calibrate)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from harness.contract.errors import PASSED
from harness.contract.robot_file import ROBOT_ARGUMENT


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from harness.evaluate.calibrate import calibrate, report_path

    cal = calibrate(args.logs, args.robot, args.out, params=args.params, validate=args.validate,
                    window_s=args.window, say=lambda s: print(s, file=sys.stderr, flush=True))
    print(f"calibrated {cal.robot.name} from {len(cal.fitted_from)} log(s), validated on {len(cal.validated_on)}; "
          f"{cal.iterations} iteration(s)")
    print(f"  {'parameter':24} {'value':>10} {'95 % interval':>22}  start")
    for e in cal.estimates.values():
        iv = "[{:.4g}, {:.4g}]".format(*e.interval) if e.identified else "not identified"
        print(f"  {e.name:24} {e.rounded:10.4g} {iv:>22}  {e.start:.4g}")
    print(f"  rollout error, rms of q: fitting {cal.rms_fit[0] * 1e3:.3g} -> {cal.rms_fit[1] * 1e3:.3g} mrad"
          + (f", validation {cal.rms_val[0] * 1e3:.3g} -> {cal.rms_val[1] * 1e3:.3g} mrad" if cal.rms_val else ""))
    print(f"  robot file: {args.out}  (report: {report_path(Path(args.out))})")
    return PASSED


def add_calibrate_command(sub) -> None:
    c = sub.add_parser("calibrate", help="fit the sim plant's dynamics (armature, damping, friction, payload, delay) "
                       "to an arm's run logs",
                       description="Fit per joint armature, viscous damping and Coulomb friction, an end-effector "
                       "payload and the command-to-torque delay by open-loop rollouts of the logged states under the "
                       "logged torques (mujoco.sysid), and write a robot file with a dynamics: block (95 % intervals; "
                       "what the data do not excite is reported, not written) and its HTML report beside it.")
    c.add_argument("logs", nargs="+", metavar="LOG_OR_FOLDER", help="run logs (.mcap) or folders holding them")
    c.add_argument("--robot", required=True, help=f"the arm the logs are of: {ROBOT_ARGUMENT}; the fit starts from it")
    c.add_argument("--out", type=Path, required=True, metavar="ROBOT_lab.yaml", help="the robot file to write")
    c.add_argument("--params", metavar="LIST", help="what to fit, comma separated, of armature, damping, "
                   "frictionloss, payload, delay (default: all)")
    c.add_argument("--validate", nargs="+", metavar="LOG", help="validation logs (default: every other log given; "
                   "of a single log, its last quarter)")
    c.add_argument("--window", type=float, default=0.3, metavar="S",
                   help="length of each open-loop rollout, s (default 0.3)")
    c.set_defaults(fn=_cmd_calibrate)
