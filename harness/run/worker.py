"""One suite job in its own process: ``python -m harness.run.worker --scenario F --out DIR --result R.json``.

A separate process per scenario, so a crash (exception, segfault, hang) costs
that scenario only; the suite reads ``R.json`` and the captured stderr.
Exit 0: the run was made (passed or not, see the JSON), or refused as its scenario
expects (``expect: error``: the JSON's outcome is ``refused``); 2: it could not be
made (bad scenario, unreachable path, processes not ready: the message; a bug:
its traceback), as harness.contract.errors maps them.
"""

from __future__ import annotations

import argparse
import json
import sys
import traceback
from pathlib import Path

from harness.contract import vocabulary as vocab
from harness.contract.errors import HilError, Interrupted, exit_status
from harness.contract.scenario import declared_expectation
from harness.evaluate.metrics import json_safe
from harness.run.runner import run_scenario
from harness.run.signals import stop_on_signals
from harness.transport.node import die_with_parent


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m harness.run.worker")
    p.add_argument("--scenario", required=True, type=Path)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--result", required=True, type=Path)
    p.add_argument("--seed", type=int)
    p.add_argument("--clock")
    p.add_argument("--plant")
    p.add_argument("--robot-ip", help="the arm's address, for plant fr3 (the suite's --arm, or the Dask worker's)")
    a = p.parse_args(argv)
    try:
        with stop_on_signals() as stop:  # SIGTERM from the suite: stop the run in order and report it
            # a Dask worker killed with SIGKILL sends no SIGTERM: the kernel does, so the run still stops in order
            die_with_parent()
            r = run_scenario(a.scenario, plant=a.plant, clock=a.clock, seed=a.seed, out=a.out, robot_ip=a.robot_ip,
                             say=lambda s: print(s, file=sys.stderr, flush=True), interrupt=stop.event)
    except HilError as exc:
        print(f"error: {exc}", file=sys.stderr)
        if declared_expectation(a.scenario) == "error" and not isinstance(exc, Interrupted):
            a.result.write_text(json.dumps({"outcome": vocab.REFUSED, "passed": True, "verdict": "error", "expect": "error",
                                            "error": str(exc), "run_dir": None, "log_path": None, "plot_path": None,
                                            "metrics": {}, "checks": [], "problems": [f"refused as expected: {exc}"]}, indent=2))
            return 0
        return exit_status(exc)
    except Exception as exc:
        traceback.print_exc()
        return exit_status(exc)
    doc = {
        "outcome": r.outcome, "passed": r.passed, "verdict": r.verdict, "expect": r.scenario.expect, "run_dir": str(r.run_dir), "log_path": str(r.log_path),
        "plot_path": str(r.plot_path) if r.plot_path else None,
        "metrics": json_safe(r.metrics),
        "checks": [c.as_dict() for c in r.checks],
        "problems": r.problems,
    }
    a.result.write_text(json.dumps(doc, indent=2))
    return stop.exit_status if r.outcome == vocab.INTERRUPTED else 0


if __name__ == "__main__":
    sys.exit(main())
