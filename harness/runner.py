"""Running one scenario: plant and controller as real processes, the recorder as a tap.

Order of a run: validate everything that can be validated (scenario, path IK)
before any process starts; start the processes on a fresh namespace and port;
wait until both say ready; say start; wait for the plant to finish or abort;
say stop; make sure no process is left (a hung one is killed and that is
reported); close the log; score the run from the log alone.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from harness import wire
from harness.provenance import provenance
from harness.recorder import Recorder
from harness.reference_file import compute_reference, save_reference
from harness.robots import load_robot
from harness.runlog import read_log
from harness.metrics import CheckResult, compute_metrics, evaluate_checks
from harness.checks import as_check_results, check_log
from harness.seal import seal_log, sha256
from harness.scenario import Scenario, load_scenario
from harness.session import free_port, open_session

READY_TIMEOUT_S = 60.0
EXIT_TIMEOUT_S = 5.0


class RunError(RuntimeError):
    """A run that could not be carried out (as opposed to one that ran and failed its checks)."""


@dataclass
class RunResult:
    scenario: Scenario
    run_dir: Path
    log_path: Path
    outcome: str  # finished | aborted | failed
    metrics: dict
    checks: list[CheckResult]
    problems: list[str] = field(default_factory=list)  # processes that crashed, hung or were killed
    events: list[wire.Event] = field(default_factory=list)
    plot_path: Path | None = None

    @property
    def passed(self) -> bool:
        return self.outcome == wire.FINISHED and not self.problems and all(c.passed for c in self.checks)


class _Watch:
    """The runner's view of the status channel."""

    def __init__(self) -> None:
        self.heard: dict[str, set[str]] = {}  # node -> the peers it has heard (from its ready)
        self.plant_end: wire.Status | None = None
        self.changed = threading.Condition()

    def meshed(self, nodes: tuple[str, ...]) -> bool:
        """Every node is ready and has heard every other one."""
        return all(n in self.heard and set(nodes) - {n} <= self.heard[n] for n in nodes)

    def on_status(self, sample) -> None:
        try:
            st = wire.Status.decode(sample.payload.to_bytes())
        except wire.WireError:
            return
        with self.changed:
            if st.state == wire.READY:
                self.heard[st.node] = set(filter(None, st.detail.split(",")))
            elif st.node == "plant" and st.state in (wire.FINISHED, wire.ABORTED):
                self.plant_end = st
            self.changed.notify_all()

    def wait(self, pred: Callable[[], bool], timeout: float) -> bool:
        with self.changed:
            return self.changed.wait_for(pred, timeout)


def _run_dir(out: Path, name: str) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    d = out / f"{name}-{stamp}"
    n = 1
    while d.exists():
        n += 1
        d = out / f"{name}-{stamp}-{n}"
    d.mkdir(parents=True)
    return d


def _tail(path: Path, n: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


def _spawn(module: str, args: list[str], log: Path, env: dict) -> subprocess.Popen:
    f = open(log, "wb")
    try:
        return subprocess.Popen([sys.executable, "-m", module, *args], stdout=f, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)  # a Ctrl-C in the terminal reaches the runner, which stops them in order
    finally:
        f.close()


def plant_module(scenario: Scenario, robot_ip: str | None = None) -> str:
    if scenario.plant == "sim":
        return "plant_sim"
    if not robot_ip:
        raise RunError("plant fr3 needs the robot's address: --robot-ip IP (e.g. 127.0.0.1 for `make fr3-emulator`)")
    return "fr3_bridge"


def run_scenario(
    path: str | Path,
    *,
    plant: str | None = None,
    clock: str | None = None,
    seed: int | None = None,
    out: str | Path = "runs",
    zenoh_config: str | None = None,
    say: Callable[[str], None] = lambda s: None,
    controller_env: dict | None = None,
    robot_ip: str | None = None,
) -> RunResult:
    path = Path(path)
    scenario = load_scenario(path, {"plant": plant, "clock": clock, "seed": seed})
    module = plant_module(scenario, robot_ip)
    robot = load_robot(scenario.robot)
    say(f"solving the reference ({scenario.path.kind}, {scenario.n_steps} steps) ...")
    ref = compute_reference(scenario)  # an unreachable path fails here, before any process starts

    run_dir = _run_dir(Path(out), scenario.name)
    scenario_copy = run_dir / "scenario.yaml"
    # the effective scenario: overrides applied, so the processes and the log agree on what ran
    text = path.read_text()
    effective = scenario.model_dump(mode="json")
    scenario_copy.write_text(json.dumps(effective, indent=2))
    ref_path = run_dir / "reference.npz"
    save_reference(ref, ref_path)
    log_path = run_dir / "run.mcap"

    port = free_port()
    ns = f"hil/run_{uuid.uuid4().hex[:12]}"
    session = open_session(port, hub=True, config_file=zenoh_config)
    watch = _Watch()
    status_sub = session.declare_subscriber(wire.key(ns, wire.STATUS), watch.on_status)
    meta = {
        "run": {"scenario": scenario.name, "seed": str(scenario.seed), "clock": scenario.clock, "plant": scenario.plant,
                "robot": scenario.robot, "namespace": ns, "started_at": _dt.datetime.now().isoformat(timespec="seconds")},
        "scenario": {"file": str(path), "text": text, "effective": json.dumps(effective)},
        "versions": provenance(),
    }
    # what audit needs: the scenario as written and the joint reference the processes used, each with its
    # sha256 in the "attachments" metadata (add further attachments to this list before the hashes)
    attachments = [("scenario.yaml", text.encode(), "application/yaml"),
                   ("reference.npz", ref_path.read_bytes(), "application/x-npz")]
    model_file = getattr(scenario.controller, "model", None)
    if model_file:  # the learned model the controller loads: audit recomputes the commands with these bytes
        attachments.append(("model.npz", Path(model_file).read_bytes(), "application/x-npz"))
    meta["attachments"] = {name: sha256(data) for name, data, _mt in attachments}
    recorder = Recorder(log_path, session, ns, metadata=meta, attachments=attachments)
    recorder.start()
    starter = session.declare_publisher(wire.key(ns, wire.STATUS))
    seq = 0

    def tell(state: str) -> None:
        nonlocal seq
        starter.put(wire.Status(time.time_ns(), "runner", state).encode(), attachment=wire.seq_attachment(seq))
        seq += 1

    plant_port = free_port()
    common = ["--scenario", str(scenario_copy), "--reference", str(ref_path), "--ns", ns, "--port", str(port)]
    if zenoh_config:
        common += ["--zenoh-config", zenoh_config]
    env = dict(os.environ)
    procs: dict[str, subprocess.Popen] = {}
    logs = {"plant": run_dir / "plant.log", "controller": run_dir / "controller.log"}
    problems: list[str] = []
    outcome = "failed"
    try:
        say(f"starting plant ({module}) and controller ({scenario.controller.kind}) on {ns} ...")
        bridge_args = ["--robot-ip", robot_ip] if module == "fr3_bridge" else []  # fr3: the bridge drives the arm
        procs["plant"] = _spawn(module, [*common, "--listen-port", str(plant_port), *bridge_args], logs["plant"], env)
        procs["controller"] = _spawn("controller", [*common, "--connect-port", str(plant_port)], logs["controller"],
                                     {**env, **(controller_env or {})})

        def exited() -> list[str]:
            return [n for n, p in procs.items() if p.poll() is not None]

        nodes = ("plant", "controller")
        ready_by = time.monotonic() + READY_TIMEOUT_S
        # a process that exits says nothing on the wire, so the exit is polled, not waited for
        while not watch.wait(lambda: watch.meshed(nodes) or bool(exited()), 0.1) and time.monotonic() < ready_by:
            pass
        if not (watch.meshed(nodes) or exited()):
            raise RunError(f"plant/controller not ready within {READY_TIMEOUT_S:.0f} s "
                           f"(who heard whom: { {n: sorted(h) for n, h in watch.heard.items()} })")
        if exited():
            name = exited()[0]
            raise RunError(f"{name} exited with code {procs[name].returncode} before it was ready:\n{_tail(logs[name])}")
        tell(wire.START)
        say(f"running {scenario.duration_s:g} s ({scenario.clock}) ...")
        budget = scenario.duration_s * (1.0 if scenario.clock == "realtime" else 20.0) + 60.0
        deadline = time.monotonic() + budget
        # a dead process gets this long for the plant to notice on its own (watchdog, lockstep timeout)
        grace = (scenario.watchdog_ms / 1e3 + 1.0) if scenario.clock == "realtime" else scenario.lockstep_timeout_s + 1.0
        died_at: float | None = None
        while watch.plant_end is None and time.monotonic() < deadline:
            watch.wait(lambda: watch.plant_end is not None, 0.05)
            gone = exited()
            if gone and died_at is None:
                died_at = time.monotonic()
                for n in gone:
                    if procs[n].returncode != 0:
                        problems.append(f"{n} exited with code {procs[n].returncode} mid-run:\n{_tail(logs[n])}")
            # a plant that exited sent its final status first: give that time to arrive, even under load
            if died_at is not None and time.monotonic() - died_at > (EXIT_TIMEOUT_S if "plant" in gone else grace):
                break
        if watch.plant_end is None:
            if time.monotonic() >= deadline:
                problems.append(f"run did not end within {budget:.0f} s of wall time")
            outcome = wire.ABORTED
        else:
            outcome = watch.plant_end.state
    finally:
        tell(wire.STOP)
        for name, p in procs.items():
            try:
                rc = p.wait(EXIT_TIMEOUT_S)
                if rc not in (0, 1) and not any(pr.startswith(name) for pr in problems):
                    problems.append(f"{name} exited with code {rc}:\n{_tail(logs[name])}")
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
                problems.append(f"{name} did not exit within {EXIT_TIMEOUT_S:.0f} s of the stop and was killed")
        recorder.wait_idle(0.2, 2.0)  # last in-flight samples reach the recorder
        status_sub.undeclare()
        recorder.close()
        session.close()

    log = read_log(log_path)
    metrics = compute_metrics(log, robot)
    checks = evaluate_checks(metrics, scenario.checks, [e for _, _, e in log.events])
    checks += as_check_results(check_log(log, scenario=scenario, robot=robot))  # harness.checks: the log properties
    try:
        seal_log(log_path, metrics)  # metrics and message digests into the MCAP itself (harness.seal)
    except Exception as exc:  # the log stays as recorded; audit will say it is unsealed
        problems.append(f"sealing the log failed: {exc}")
    # NaN (a metric with no data) becomes null: metrics.json stays strict JSON for other tools
    clean = {k: (None if isinstance(v, float) and v != v else v) for k, v in metrics.items()}
    (run_dir / "metrics.json").write_text(json.dumps(clean, indent=2, sort_keys=True))
    plot_path = run_dir / "run.png"
    try:
        from harness.report import plot_run

        plot_run(log, robot, plot_path)
    except Exception as exc:  # a plot is a convenience; its failure must not hide the run's result
        problems.append(f"plot failed: {exc}")
        plot_path = None
    return RunResult(scenario, run_dir, log_path, outcome, metrics, checks, problems,
                     [e for _, _, e in log.events], plot_path)
