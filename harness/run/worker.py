"""One suite job in its own process: ``python -m harness.run.worker --scenario F --out DIR --result R.json``.

A separate process per scenario, so a crash (exception, segfault, hang) costs
that scenario only; the suite reads ``R.json`` and the captured stderr.

``python -m harness.run.worker --serve``: the same, one job after another in one long-lived process that
keeps its imports and its warm server (harness.run.warm) for the runs' processes: each line on stdin is a
job, ``{"argv": [the arguments above], "stderr": FILE}``; for each it writes ``{"rc": N}`` on stdout once
the job's R.json is written. A crash still costs one job (the suite starts a new worker for the next), and
the job's stderr, a crash's included, is in its FILE.
Exit 0: the run was made (passed or not, see the JSON), or refused as its scenario
expects (``expect: error``: the JSON's outcome is ``refused``); 2: it could not be
made (bad scenario, unreachable path, processes not ready: the message; a bug:
its traceback), as harness.contract.errors maps them.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import traceback
from pathlib import Path

from harness.contract import vocabulary as vocab
from harness.contract.errors import HilError, Interrupted, exit_status
from harness.contract.scenario import declared_expectation, declared_repeat
from harness.evaluate.results import WorkerResult
from harness.run.repeat import run_repeated
from harness.run.runner import run_scenario
from harness.run.signals import stop_on_signals
from harness.transport.node import die_with_parent


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m harness.run.worker")
    p.add_argument("--scenario", required=True, type=Path)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--result", required=True, type=Path)
    p.add_argument("--seed", type=int)
    p.add_argument("--clock")
    p.add_argument("--plant")
    p.add_argument("--robot-ip", help="the arm's address, for plant fr3 (the suite's --arm, or the Dask worker's)")
    p.add_argument("--repeat", type=int, help="runs of the scenario (default: its repeat): harness.run.repeat")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv == ["--serve"]:
        return serve()
    a = _parser().parse_args(argv)
    with stop_on_signals() as stop:  # SIGTERM from the suite: stop the run in order and report it
        # a Dask worker killed with SIGKILL sends no SIGTERM: the kernel does, so the run still stops in order
        die_with_parent()
        return run_job(a, stop)


def serve() -> int:
    """Jobs from stdin, one at a time, until stdin closes or a stop signal ends a job (see the module doc)."""
    out = sys.stdout
    sys.stdout = sys.stderr  # whatever a run prints goes to the job's stderr file, not into the answers
    with stop_on_signals() as stop:
        die_with_parent()
        for line in sys.stdin:
            req = json.loads(line)
            saved = os.dup(2)
            fd = os.open(req["stderr"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(fd, 2)
            os.close(fd)
            try:
                rc = run_job(_parser().parse_args(req["argv"]), stop, warm=True)
            finally:
                sys.stderr.flush()
                os.dup2(saved, 2)
                os.close(saved)
            out.write(json.dumps({"rc": rc}) + "\n")
            out.flush()
            if stop.event.is_set():
                return rc
    return 0


def run_job(a: argparse.Namespace, stop, warm: bool = False) -> int:
    """The job ``a`` asks for, its R.json written; the exit status ``main`` gives it."""
    try:
        options = dict(plant=a.plant, clock=a.clock, seed=a.seed, out=a.out, robot_ip=a.robot_ip,
                       say=lambda s: print(s, file=sys.stderr, flush=True), interrupt=stop.event, warm=warm)
        if (a.repeat or declared_repeat(a.scenario)) > 1:
            return _run_repeated(a, stop, options)
        r = run_scenario(a.scenario, **options)
    except HilError as exc:
        print(f"error: {exc}", file=sys.stderr)
        if declared_expectation(a.scenario) == "error" and not isinstance(exc, Interrupted):
            _write(a.result, WorkerResult.refused(str(exc)))
            return 0
        return exit_status(exc)
    except Exception as exc:
        traceback.print_exc()
        return exit_status(exc)
    _write(a.result, WorkerResult.of_run(r))
    return stop.exit_status if r.outcome == vocab.INTERRUPTED else 0


def _run_repeated(a: argparse.Namespace, stop, options: dict) -> int:
    """A job of repeats: R.json describes the run a one-run report shows (the first that did not pass), with the
    repeats' verdict, the metrics' medians, and the ``repeat`` block (RepeatResult.as_dict)."""
    res = run_repeated(a.scenario, repeat=a.repeat, **options)
    _write(a.result, WorkerResult.of_repeats(res))
    return stop.exit_status if res.outcome == vocab.INTERRUPTED else 0


def _write(path: Path, w: WorkerResult) -> None:
    path.write_text(json.dumps(w.to_dict(), indent=2))


if __name__ == "__main__":
    sys.exit(main())
