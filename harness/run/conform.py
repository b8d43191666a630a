"""``hil conform``: does an external controller speak the wire as docs/wire.md says?

It makes a short scenario with ``controller: {kind: external}`` (a hypotrochoid on the chosen arm and
clock), starts the run, starts the user's controller command once ``connect.json`` exists (``{connect}``
in the command is replaced by its path), and judges the log with the rules that are about the
controller rather than the control: every state answered exactly once, with the state's sequence number,
one finite value per joint within the torque limits, within the deadline, and nothing refused.
"""

from __future__ import annotations

import re
import shlex
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import yaml

from harness.contract.errors import RunError
from harness.contract.robot_file import anchor_robot, robot_label
from harness.evaluate.verdict import Check
from harness.run.runner import RunResult, run_scenario

RULES = ("commands_finite", "torque_limits", "sequence", "answered_once", "complete", "latency", "refused")


@dataclass
class Conformance:
    result: RunResult
    checks: list[Check]
    controller_exit: int | None
    controller_output: str = field(repr=False, default="")

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks) and self.controller_exit == 0


def conform(command: str, *, robot: str = "serial_3r", clock: str = "lockstep", duration_s: float = 2.0,
            out: str | Path = "runs", timeout_s: float = 60.0, say: Callable[[str], None] = lambda s: None) -> Conformance:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    label = robot_label(robot)
    robot = str(anchor_robot(robot, Path.cwd()))  # the scenario is written elsewhere: a file by its full path
    scenario = out / f"conform_{label}_{clock}.yaml"
    scenario.write_text(yaml.safe_dump({
        "name": f"conform_{label}_{clock}", "robot": robot, "clock": clock, "duration_s": duration_s,
        "watchdog_ms": 200, "controller": {"kind": "external", "external_timeout_s": timeout_s},
        "path": {"kind": "hypotrochoid", "c": 0.03, "period_s": duration_s},
        "checks": {"allow_error_events": False},
    }, sort_keys=False))
    said: list[str] = []
    box: dict = {}

    def relay(s: str) -> None:
        said.append(s)
        say(s)

    def go() -> None:
        try:
            box["result"] = run_scenario(scenario, out=out, say=relay)
        except BaseException as exc:  # handed to the caller's thread
            box["error"] = exc

    t = threading.Thread(target=go, daemon=True)
    t.start()
    connect = None
    while connect is None and t.is_alive():
        m = next((re.search(r"to join: (\S+connect\.json)", s) for s in said if "to join" in s), None)
        connect = m.group(1) if m else None
        time.sleep(0.05)
    proc = None
    if connect is not None:
        argv = [a.replace("{connect}", connect) for a in shlex.split(command)]
        say(f"starting the controller: {' '.join(argv)}")
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    t.join()
    output = ""
    if proc is not None:
        try:
            output = proc.communicate(timeout=30)[0].decode(errors="replace")
        except subprocess.TimeoutExpired:
            proc.kill()
            output = proc.communicate()[0].decode(errors="replace")
    if "error" in box:
        err = box["error"]
        if isinstance(err, RunError):
            raise RunError(f"{err}\ncontroller output:\n{output[-2000:]}") from None
        raise err
    res: RunResult = box["result"]
    checks = [c for c in res.checks if c.name in RULES]
    return Conformance(res, checks, proc.returncode if proc is not None else None, output)
