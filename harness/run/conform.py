"""``hil conform``: does an external controller speak the wire as docs/wire.md says?

It makes a short scenario with ``controller: {kind: external}`` (a hypotrochoid on the chosen arm and
clock, every other value a real run's default: the watchdog, the latency deadline, the lockstep timeout),
starts the run, starts the user's controller command once ``connect.json`` exists (``{connect}`` in the
command is replaced by its path; its output goes to the run folder's ``controller.log``), and judges:

- ``joined``: the controller said ready, signed with the run key, in this run's wire version, having
  heard the plant (else the run never starts, and this says which of these it got wrong);
- the log rules that are about the controller rather than the control (``RULES``): every state answered
  exactly once, naming that state, with one finite value per joint within the torque limits, within the
  deadline, and nothing refused;
- ``exit_status``: the controller's exit status contract (``EXIT_CONTRACT``).
"""

from __future__ import annotations

import re
import shlex
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import yaml

from harness.contract import vocabulary as vocab
from harness.contract import wire
from harness.contract.errors import HilError, Interrupted, RunError
from harness.contract.vocabulary import Clock
from harness.evaluate.results import RunResult
from harness.evaluate.verdict import FAIL, PASS, SKIP, Check
from harness.run.processes import tail

RULES = ("command_shape", "commands_finite", "torque_limits", "sequence", "answered_once", "complete", "latency",
         "refused")
EXIT_WAIT_S = 5.0  # how long after the run's end the controller has to exit
EXIT_CONTRACT = (f"the controller exits with status 0 within {EXIT_WAIT_S:g} s of the run's end (the runner's "
                 "stop, or the plant's finished or aborted status); any other status, or still running then, fails")
CONTROLLER_LOG = "controller.log"


@dataclass
class Conformance:
    result: RunResult | None  # None: the run never started (see the ``joined`` check)
    checks: list[Check]
    controller_exit: int | None
    run_dir: Path | None = None

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    @property
    def controller_log(self) -> Path | None:
        return self.run_dir / CONTROLLER_LOG if self.run_dir is not None else None

    @property
    def log_path(self) -> Path | None:
        return self.result.log_path if self.result is not None else (self.run_dir / "run.mcap" if self.run_dir else None)


def conform(command: str, *, robot: str = "serial_3r", clock: str = Clock.LOCKSTEP.value, duration_s: float = 2.0,
            out: str | Path = "runs", timeout_s: float = 60.0, say: Callable[[str], None] = lambda s: None) -> Conformance:
    # imported when a run is made, not when the CLI builds its help from EXIT_CONTRACT
    from harness.contract.robot_file import anchor_robot, robot_label
    from harness.run.runner import CONNECT_FILE, run_scenario

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    label = robot_label(robot)
    robot = str(anchor_robot(robot, Path.cwd()))  # the scenario is written elsewhere: a file by its full path
    scenario = out / f"conform_{label}_{clock}.yaml"
    scenario.write_text(yaml.safe_dump({
        "name": f"conform_{label}_{clock}", "robot": robot, "clock": clock, "duration_s": duration_s,
        "controller": {"kind": "external", "external_timeout_s": timeout_s},
        "path": {"kind": "hypotrochoid", "c": 0.03, "period_s": duration_s},
        "checks": {"allow_error_events": False},
    }, sort_keys=False))
    said: list[str] = []
    box: dict = {}
    gave_up = threading.Event()  # the controller exited before the run started: stop waiting for it

    def relay(s: str) -> None:
        said.append(s)
        say(s)

    def go() -> None:
        try:
            box["result"] = run_scenario(scenario, out=out, say=relay, interrupt=gave_up)
        except BaseException as exc:  # handed to the caller's thread
            box["error"] = exc

    t = threading.Thread(target=go, daemon=True)
    t.start()
    connect = None
    while connect is None and t.is_alive():
        m = next((re.search(rf"to join: (\S+{CONNECT_FILE})", s) for s in said if "to join" in s), None)
        connect = m.group(1) if m else None
        time.sleep(0.05)
    if connect is None:
        t.join()
        if "error" in box:
            raise box["error"]
        raise RunError("the run ended before it wrote connect.json")  # cannot happen with an external controller
    run_dir = Path(connect).parent
    argv = [a.replace("{connect}", connect) for a in shlex.split(command)]
    say(f"starting the controller: {' '.join(argv)} (output: {run_dir / CONTROLLER_LOG})")
    with open(run_dir / CONTROLLER_LOG, "wb") as log_file:
        try:
            proc = subprocess.Popen(argv, stdout=log_file, stderr=subprocess.STDOUT)
        except OSError as exc:
            gave_up.set()
            t.join()
            raise RunError(f"cannot start the controller {argv[0]!r}: {exc.strerror or exc}") from None
        while t.is_alive():
            t.join(0.1)
            if proc.poll() is not None and not any(s.startswith("running ") for s in said):
                gave_up.set()
        rc = _reap(proc, wait_s=EXIT_WAIT_S if "result" in box else 0.0)
    if "result" in box:
        res = box["result"]
        joined = Check("joined", PASS, f"ready with the run key's MAC in wire version {wire.WIRE_VERSION}, "
                       "having heard the plant")
        return Conformance(res, [joined, *(c for c in res.checks if c.name in RULES), _exit_check(rc)], rc, run_dir)
    err = box["error"]
    if not isinstance(err, (RunError, Interrupted)):
        raise err
    # Interrupted: the runner stopped waiting because the controller had exited (gave_up)
    exited = proc.returncode if isinstance(err, Interrupted) else None
    joined = _why_not_joined(run_dir, exited, timeout_s)
    if joined is None and exited is not None:
        joined = Check("joined", FAIL, f"the controller exited with status {exited} before it joined", exited, 0)
    if joined is None:  # not the controller's handshake: the run could not be made
        raise RunError(f"{err}\ncontroller output ({run_dir / CONTROLLER_LOG}):\n{tail(run_dir / CONTROLLER_LOG)}") from None
    return Conformance(None, [joined, Check("exit_status", SKIP, "the run never started")], rc, run_dir)


def _reap(proc: subprocess.Popen, wait_s: float) -> int | None:
    """The controller's exit status; after ``wait_s`` it is stopped (SIGTERM, then SIGKILL) and None."""
    try:
        return proc.wait(wait_s)
    except subprocess.TimeoutExpired:
        pass
    proc.terminate()
    try:
        proc.wait(2.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    return None


def _exit_check(rc: int | None) -> Check:
    if rc == 0:
        return Check("exit_status", PASS, "exited with status 0 after the run's end", 0, 0)
    what = f"still running {EXIT_WAIT_S:g} s after the run's end (stopped)" if rc is None else f"exited with status {rc}"
    return Check("exit_status", FAIL, f"{what}; the contract: {EXIT_CONTRACT}", rc, 0)


def _why_not_joined(run_dir: Path, exited: int | None, timeout_s: float) -> Check | None:
    """Why the controller did not join, from the run's log (what the recorder heard before the run was given up);
    None when the plant was not ready either (the run failed, not the controller) or the controller did join."""
    from harness.log.reader import read_log

    try:
        log = read_log(run_dir / "run.mcap")
    except (HilError, OSError):
        return None
    ready = {}
    for _t, _s, st in log.statuses:
        if st.state == vocab.READY:
            ready[st.node] = wire.parse_handshake(st.detail)
    if vocab.PLANT not in ready:
        return None
    if vocab.CONTROLLER in ready:
        version, heard = ready[vocab.CONTROLLER]
        if version != wire.WIRE_VERSION:
            return Check("joined", FAIL, f"the controller announced wire version {version}; this run speaks "
                         f"{wire.WIRE_VERSION} (docs/wire.md)")
        if vocab.PLANT not in heard:
            return Check("joined", FAIL, f"the controller's ready never named the plant as heard (heard {heard})")
        return None  # it joined: what ended the run is not the controller's handshake
    rec = log.metadata.get("recorder", {})
    forged = int(rec.get("samples_unauthenticated", 0) or 0)
    if forged:
        return Check("joined", FAIL, f"no ready status with the run key's MAC within {timeout_s:g} s; {forged} message(s) "
                     f"on the run's namespace without it ({rec.get('unauthenticated_keys', '')}): signed with "
                     "another key?", forged, 0)
    if exited is not None:
        return Check("joined", FAIL, f"the controller exited with status {exited} before it joined", exited, 0)
    return Check("joined", FAIL, f"the controller sent no ready status within {timeout_s:g} s")
