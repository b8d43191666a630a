"""Running one scenario: plant and controller as real processes, the recorder as a tap.

Four phases, each a function of the previous one's result:

- ``prepare``: everything that can be validated is, before anything is written or started: the
  scenario (with the robot), the plant and its address, the Zenoh configuration, the controller's
  files, the path's IK. A user error ends here, with a ``HilError`` and no run folder.
- ``launch``: the run folder (scenario copy, reference, log), a fresh namespace and port, the
  recorder, the plant and controller processes; waits until each has heard the other, says start.
- ``supervise``: waits for the plant to finish or abort (or a process to die, or the wall-time budget
  to pass), says stop, makes sure no process is left (a hung one is killed and that is reported).
- ``score``: from the log alone: metrics, checks, seal, metrics.json, the plot.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import shutil
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from harness.contract import auth, wire
from harness.contract import vocabulary as vocab
from harness.contract.controllers import ExternalController, file_attachment_name
from harness.contract.errors import HilError, Interrupted, RunError, ScenarioError
from harness.contract.files import read_user_text
from harness.contract.plants import PLANTS
from harness.contract.reference import JointReference, reference_bytes
from harness.contract.scenario import Scenario, load_scenario
from harness.contract.vocabulary import Clock, Outcome
from harness.evaluate.checks import check_log
from harness.evaluate.metrics import compute_metrics, json_safe
from harness.evaluate.results import RunResult
from harness.log import signing
from harness.log.provenance import provenance
from harness.log.reader import read_log
from harness.log.recorder import Recorder
from harness.log.seal import seal_log, sha256
from harness.model.feasibility import shortfalls
from harness.model.reference import compute_reference
from harness.model.robots import Robot, load_robot
from harness.present.plot import plot_run
from harness.run.processes import process_env, tail
from harness.run.warm import can_start_warm, start_warm, wait_listening
from harness.transport.node import verify_sample
from harness.transport.session import ZenohConfigs, free_port, node_configs, open_session, read_config, wait_unlinked

if TYPE_CHECKING:
    from harness.present.live import LiveView

READY_TIMEOUT_S = 60.0
EXIT_TIMEOUT_S = 5.0
UNLINK_WAIT_S = 0.2  # after the processes exited: how long their links to the runner get to close
PLANT_EXIT_WAIT_S = 3.0  # before the start: how long a plant that said aborted gets to exit and say why
CONTROLLER_MODULE = "controller"

Say = Callable[[str], None]


# ------------------------------------------------------------------ prepare


@dataclass
class RunPlan:
    """A validated run that has not started: nothing is written yet."""

    scenario_path: Path
    scenario_text: str
    scenario: Scenario
    robot: Robot
    reference: JointReference
    plant_module: str
    plant_args: list[str]
    zenoh_configs: dict[str, str]  # node -> Zenoh configuration file; {} on loopback peer links
    attachments: list[tuple[str, bytes, str]]  # (name, bytes, media type): what audit re-derives the run from
    out: Path


def prepare(path: str | Path, *, plant: str | None = None, clock: str | None = None, seed: int | None = None,
            out: str | Path = "runs", zenoh_config: ZenohConfigs = None, robot_ip: str | None = None,
            say: Say = lambda s: None) -> RunPlan:
    path = Path(path)
    scenario = load_scenario(path, {"plant": plant, "clock": clock, "seed": seed}, robots=load_robot)
    kind = PLANTS[scenario.plant]
    module = kind.module
    plant_args: list[str] = []
    if kind.arm:
        if not robot_ip:
            raise RunError(f"plant {scenario.plant} needs the robot's address: --robot-ip IP (e.g. 127.0.0.1 for "
                           "`make fr3-emulator`)")
        plant_args = ["--robot-ip", robot_ip]  # the bridge drives the arm
    zenoh_configs = node_configs(zenoh_config)
    for file in set(zenoh_configs.values()):
        read_config(file)  # a missing or broken file is the user's error, before anything is made
    text = read_user_text(path, ScenarioError, what="scenario")  # attached to the log as written
    try:  # e.g. a model file for another robot: refused here, not after the processes started
        scenario.controller.preflight(load_robot(scenario.robot), 1.0 / scenario.control_rate_hz)
    except HilError as exc:
        raise ScenarioError(f"{path}: field controller: {exc}") from None
    say(f"solving the reference ({scenario.path.kind}, {scenario.n_steps} steps) ...")
    ref = compute_reference(scenario)  # an unreachable path fails here, before any process starts
    short = shortfalls(scenario, load_robot(scenario.robot), ref)
    if short:
        lines = "\n".join(f"  {s.describe()}" for s in short)
        if not scenario.allow_infeasible:
            raise ScenarioError(f"{path}: infeasible: the reference needs more than the arm has after the "
                                f"scenario's disturbances (no controller could track it):\n{lines}\n"
                                "(allow_infeasible: true runs it anyway)")
        say(f"warning: infeasible scenario, run anyway (allow_infeasible):\n{lines}")
    attachments = [("scenario.yaml", text.encode(), "application/yaml"),
                   ("reference.npz", reference_bytes(ref), "application/x-npz")]
    for name in scenario.controller.file_fields:  # e.g. a learned model: audit recomputes with these bytes
        value = getattr(scenario.controller, name)
        if value:
            try:
                attachments.append((file_attachment_name(name, value), Path(value).read_bytes(), "application/octet-stream"))
            except OSError as exc:
                raise ScenarioError(f"{path}: field controller.{name}: cannot read {value}: {exc.strerror}") from None
    check_free_space(Path(out), expected_log_bytes(scenario, sum(len(d) for _n, d, _mt in attachments)))
    return RunPlan(path, text, scenario, load_robot(scenario.robot), ref, module, plant_args, zenoh_configs,
                   attachments, Path(out))


def expected_log_bytes(scenario: Scenario, attachment_bytes: int) -> int:
    """A generous bound on what a run writes: ~5 messages per control step (state, command, reference,
    estimate, status) of at most 250 B each after compression, the bridge's 1 kHz raw states, the
    attachments; twice, since sealing writes a copy before it replaces the original."""
    per_s = scenario.control_rate_hz * 5 * 250 + (1000 * 350 if PLANTS[scenario.plant].arm else 0)
    return int(2 * (scenario.duration_s * per_s + attachment_bytes) + (1 << 20))


def check_free_space(out: Path, need: int) -> None:
    """No motion without a log: refuse to start when the run's folder cannot hold it."""
    folder = out
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    free = shutil.disk_usage(folder).free
    if free < need:
        raise RunError(f"{out}: {free / 1e6:.1f} MB free, the run's log needs about {need / 1e6:.1f} MB "
                       "(free some space or give --out elsewhere)")


# ------------------------------------------------------------------ launch


class Watch:
    """The runner's view of the status channel: only statuses signed with the run key count."""

    def __init__(self, key: bytes | None = None) -> None:
        self.key = key  # None: every readable status counts (a test's watch without a run)
        self.mismatch: dict[str, str | None] = {}  # node -> the wire version it announced, when not ours
        self.heard: dict[str, set[str]] = {}  # node -> the peers it has heard (from its ready)
        self.plant_end: wire.Status | None = None
        self.changed = threading.Condition()

    def meshed(self, nodes: tuple[str, ...]) -> bool:
        """Every node is ready and has heard every other one."""
        return all(n in self.heard and set(nodes) - {n} <= self.heard[n] for n in nodes)

    def on_status(self, sample) -> None:
        got = verify_sample(self.key, sample)
        if got is None:
            return
        try:
            st = wire.Status.decode(got[1])
        except wire.WireError:
            return
        self.heard_status(st)

    def heard_status(self, st: wire.Status) -> None:
        with self.changed:
            if st.state == vocab.READY:
                version, heard = wire.parse_handshake(st.detail)
                if version != wire.WIRE_VERSION:
                    self.mismatch[st.node] = version
                self.heard[st.node] = set(heard)
            elif st.node == vocab.PLANT and st.state in vocab.ENDED:
                self.plant_end = st
            self.changed.notify_all()

    def wait(self, pred: Callable[[], bool], timeout: float) -> bool:
        with self.changed:
            return self.changed.wait_for(pred, timeout)


@dataclass
class Launched:
    """A run in progress: its folder, wire, recorder and processes."""

    plan: RunPlan
    run_dir: Path
    log_path: Path
    ns: str
    session: object
    recorder: Recorder
    watch: Watch
    status_sub: object
    starter: object
    key: bytes = b""
    token: object = None  # the runner's liveliness token: its processes stop when it vanishes
    live: LiveView | None = None  # hil run --live: a Foxglove server beside the recorder
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)
    logs: dict[str, Path] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    key_fd: int | None = None  # the memfd an external controller reads the run key from (_hold_key_file)
    _seq: int = 0

    def tell(self, state: str) -> None:
        detail = wire.handshake_detail() if state == vocab.START else ""
        payload = wire.Status(time.time_ns(), vocab.RUNNER, state, detail=detail).encode()
        self.starter.put(payload, attachment=auth.signed_attachment(self.key, wire.key(self.ns, wire.STATUS), self._seq, payload))
        self._seq += 1

    def exited(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is not None]


def _run_dir(out: Path, name: str) -> Path:
    """A new folder under ``out``; a name already taken (by anything: a folder, a file, a dangling
    symlink, another runner this second) gets the next number."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    if out.exists() and not out.is_dir():
        raise RunError(f"--out {out}: a file, not a folder for run folders")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a file further up, a read-only place
        raise RunError(f"--out {out}: cannot make the folder for run folders: {exc.strerror or exc}") from None
    for n in range(1, 1000):
        d = out / (f"{name}-{stamp}" if n == 1 else f"{name}-{stamp}-{n}")
        try:
            d.mkdir()
            return d
        except FileExistsError:
            continue
        except OSError as exc:
            raise RunError(f"--out {out}: cannot make the run folder {d.name}: {exc.strerror or exc}") from None
    raise RunError(f"--out {out}: every run folder name for {name}-{stamp} is taken")


NETNS_ENV = "HIL_NETNS_"  # + the module, upper case: HIL_NETNS_CONTROLLER=NS runs the controller in netns NS


def _spawn(module: str, args: list[str], log: Path, env: dict, key: bytes, warm: bool = False):
    """``python -m module args``, the run key on an inherited pipe (never on a command line or a disk);
    ``warm``: forked from the warm server instead where it can be (harness.run.warm), the same process to
    the run.
    ``$HIL_NETNS_<MODULE>`` (CONTROLLER, PLANT_SIM, FR3_BRIDGE) starts it under ``ip netns exec NS``: a
    second host on one machine, for the multi-host test (tests/test_netns.py); ip execs in place, so the
    pipe, the PID and the parent-death signal are the process's own."""
    netns = os.environ.get(NETNS_ENV + module.upper(), "")
    if warm and not netns and can_start_warm(module, env):
        return start_warm(module, args, log, env, key)
    f = open(log, "wb")
    fd = auth.key_pipe(key)
    try:
        return subprocess.Popen([*(["ip", "netns", "exec", netns] if netns else []), sys.executable, "-m", module,
                                 *args, "--key-fd", str(fd)], stdout=f,
                                stderr=subprocess.STDOUT, env=env, pass_fds=(fd,),
                                start_new_session=True)  # a Ctrl-C in the terminal reaches the runner, which stops them in order
    finally:
        f.close()
        os.close(fd)


def run_metadata(plan: RunPlan, ns: str) -> dict[str, dict[str, str]]:
    sc = plan.scenario
    effective = sc.model_dump(mode="json")  # overrides applied, so the processes and the log agree on what ran
    meta = {
        "run": {"scenario": sc.name, "seed": str(sc.seed), "clock": sc.clock, "plant": sc.plant, "robot": sc.robot_label,
                "namespace": ns, "started_at": _dt.datetime.now().isoformat(timespec="seconds")},
        "scenario": {"file": str(plan.scenario_path), "text": plan.scenario_text, "effective": json.dumps(effective)},
        "versions": provenance(),
    }
    # each attachment with its sha256, recorded before the run starts (audit checks them against it)
    meta["attachments"] = {name: sha256(data) for name, data, _mt in plan.attachments}
    return meta


CONNECT_FILE = "connect.json"
KEY_FILE = "run.key"


def _hold_key_file(run: "Launched") -> Path:
    """A file with the run key for an external controller to read: on Linux a memfd of this process, read as
    /proc/<pid>/fd/<n> (mode 0600, and readable only by this user while this process lives), so it vanishes
    when the run stops or the runner dies, even by SIGKILL; elsewhere a 0600 file in the run folder, removed
    when the run stops."""
    if hasattr(os, "memfd_create") and os.path.isdir(f"/proc/{os.getpid()}/fd"):
        fd = os.memfd_create(KEY_FILE, os.MFD_CLOEXEC)
        try:
            os.fchmod(fd, 0o600)
            os.write(fd, run.key)
            path = Path(f"/proc/{os.getpid()}/fd/{fd}")
            if auth.read_key_file(path) == run.key:
                run.key_fd = fd
                return path
        except (OSError, HilError):
            pass
        os.close(fd)
    return auth.write_key_file(run.key, run.run_dir / KEY_FILE).resolve()


def write_connect_file(run: "Launched", port: int, plant_port: int, scenario_copy: Path, ref_path: Path) -> Path:
    """What an external controller needs to join the run (docs/wire.md), and the run key in a 0600 file beside
    it; the key file is removed when the run stops."""
    key_path = _hold_key_file(run)
    zenoh_cfg = run.plan.zenoh_configs.get(vocab.CONTROLLER)
    doc = {
        "wire_version": wire.WIRE_VERSION,
        "namespace": run.ns,
        "node": vocab.CONTROLLER,
        "connect": [] if zenoh_cfg else [f"tcp/127.0.0.1:{port}", f"tcp/127.0.0.1:{plant_port}"],
        "zenoh_config": zenoh_cfg,
        "key_file": str(key_path),  # absolute; not resolved: /proc/<pid>/fd/<n> is a link to no path
        "scenario": str(scenario_copy.resolve()),
        "reference": str(ref_path.resolve()),
        "control_rate_hz": run.plan.scenario.control_rate_hz,
        "clock": run.plan.scenario.clock,
        "command_line": (f"python -m controller --scenario SCENARIO --reference {ref_path.resolve()} --ns {run.ns} "
                         f"--port {port} --connect-port {plant_port} --key-file {key_path}"
                         + (f" --zenoh-config {zenoh_cfg}" if zenoh_cfg else "")),
    }
    path = run.run_dir / CONNECT_FILE
    path.write_text(json.dumps(doc, indent=2) + "\n")
    return path


def launch(plan: RunPlan, *, say: Say = lambda s: None, controller_env: dict | None = None, warm: bool = False,
           interrupt: threading.Event | None = None, live: tuple[str, int] | None = None) -> Launched:
    """``live`` (host, port): a Foxglove server shows the run as it happens (harness.present.live); it listens
    before anything is written, so a taken port is refused with nothing made."""
    view = None
    if live is not None:
        from harness.present.live import LiveView  # the Foxglove SDK only for a run that is watched

        view = LiveView(plan.robot, plan.reference.ee, host=live[0], port=live[1], name=plan.scenario.name)
        say(f"live view: ws://{live[0]}:{view.port} (Foxglove; layout docs/foxglove/hil.json)")
    try:
        return _launch(plan, view, say=say, controller_env=controller_env, warm=warm, interrupt=interrupt)
    except BaseException:
        if view is not None:
            view.close()
        raise


def _launch(plan: RunPlan, view: LiveView | None, *, say: Say, controller_env: dict | None, warm: bool,
            interrupt: threading.Event | None) -> Launched:
    """The run folder, the runner's wire and recorder, the plant and controller; returns once both are ready and
    told to start."""
    run_dir = _run_dir(plan.out, plan.scenario.name)
    scenario_copy, ref_path = _write_run_folder(plan, run_dir)
    port = free_port()
    run = _open_wire(plan, view, run_dir, port)
    try:
        ready_s = _start_processes(run, port, scenario_copy, ref_path, say=say, controller_env=controller_env,
                                   warm=warm)
        _wait_until_ready(run, ready_s, interrupt)
        run.tell(vocab.START)
    except BaseException:
        stop(run)
        raise
    return run


def _write_run_folder(plan: RunPlan, run_dir: Path) -> tuple[Path, Path]:
    """The scenario as validated and the reference, in the run folder: what the processes read."""
    scenario_copy = run_dir / "scenario.yaml"
    ref_path = run_dir / "reference.npz"
    try:
        scenario_copy.write_text(json.dumps(plan.scenario.model_dump(mode="json"), indent=2))
        ref_path.write_bytes(dict((n, d) for n, d, _mt in plan.attachments)["reference.npz"])
    except OSError as exc:
        raise RunError(f"cannot write the run folder {run_dir}: {exc.strerror or exc}") from None
    return scenario_copy, ref_path


def _open_wire(plan: RunPlan, view: LiveView | None, run_dir: Path, port: int) -> Launched:
    """The runner's session on a fresh namespace, the run key, the recorder started (nothing may move without a
    log), the status watch and the runner's liveliness token."""
    sc = plan.scenario
    ns = f"hil/run_{uuid.uuid4().hex[:12]}"
    session = open_session(port, hub=True, config_file=plan.zenoh_configs.get(vocab.RUNNER))
    key = auth.new_key()
    watch = Watch(key)
    status_sub = session.declare_subscriber(wire.key(ns, wire.STATUS), watch.on_status)
    log_path = run_dir / "run.mcap"
    # records in batches: the recorder hears live only what the plant and controller put live for it
    heard_live = wire.lockstep_heard_live(sc.commands_in_batches) if sc.records_in_batches else None
    recorder = Recorder(log_path, session, ns, metadata=run_metadata(plan, ns), attachments=plan.attachments, key=key,
                        heard_live=heard_live, tap=None if view is None else view.feed)  # the view: what is logged
    try:
        recorder.start()
    except BaseException:  # e.g. the disk is full: nothing may move without a log, and nothing may be left open
        session.close()
        raise
    starter = session.declare_publisher(wire.key(ns, wire.STATUS))
    token = session.liveliness().declare_token(wire.liveliness_key(ns, vocab.RUNNER))
    return Launched(plan, run_dir, log_path, ns, session, recorder, watch, status_sub, starter, key, token, view,
                    logs={vocab.PLANT: run_dir / "plant.log", vocab.CONTROLLER: run_dir / "controller.log"})


def _start_processes(run: Launched, port: int, scenario_copy: Path, ref_path: Path, *, say: Say,
                     controller_env: dict | None, warm: bool) -> float:
    """The plant and (unless it is external) the controller, each with its own Zenoh configuration and the run
    key on its pipe; returns how long they get to be ready."""
    plan, sc, configs = run.plan, run.plan.scenario, run.plan.zenoh_configs
    plant_port = free_port()
    common = ["--scenario", str(scenario_copy), "--reference", str(ref_path), "--ns", run.ns, "--port", str(port)]

    def zenoh_args(node: str) -> list[str]:
        return ["--zenoh-config", configs[node]] if configs else []

    env = process_env()  # nothing of the runner's secrets (HIL_SIGN_KEY, ...): the key comes on its pipe
    where = f"tcp/127.0.0.1:{port} (plant: tcp/127.0.0.1:{plant_port})"
    if configs:
        where = configs[vocab.RUNNER] if len(set(configs.values())) == 1 else ", ".join(
            f"{n}={f}" for n, f in configs.items())
    say(f"starting plant ({plan.plant_module}) and controller ({sc.controller.kind}) on {run.ns} via {where} ...")
    # the recorder does not hear commands live (heard_live above): both processes send their records
    batches = ["--commands-in-batches"] if sc.commands_in_batches else []
    plant_args = [*common, *zenoh_args(vocab.PLANT), "--listen-port", str(plant_port), *plan.plant_args, *batches]
    run.procs[vocab.PLANT] = _spawn(plan.plant_module, plant_args, run.logs[vocab.PLANT], env, run.key, warm)
    if warm and not configs:
        # a forked controller is up at once and would dial the plant before it listens; Zenoh's open then
        # waits half a second for the link. A cold one spends longer than that importing.
        wait_listening(plant_port, run.procs[vocab.PLANT], 2.0)
    if isinstance(sc.controller, ExternalController):
        connect = write_connect_file(run, port, plant_port, scenario_copy, ref_path)
        say(f"waiting up to {sc.controller.external_timeout_s:g} s for an external controller to join: {connect}")
        return sc.controller.external_timeout_s
    run.procs[vocab.CONTROLLER] = _spawn(CONTROLLER_MODULE, [*common, *zenoh_args(vocab.CONTROLLER),
                                                             "--connect-port", str(plant_port), *batches],
                                         run.logs[vocab.CONTROLLER], process_env(controller_env), run.key, warm)
    return READY_TIMEOUT_S


def _wait_until_ready(run: Launched, ready_s: float, interrupt: threading.Event | None) -> None:
    """Until every process has heard every other's ready; a process exiting first, an incompatible wire, the
    time running out or an interrupt is a RunError (or Interrupted) saying which."""
    watch = run.watch
    ready_by = time.monotonic() + ready_s
    # a process that exits says nothing on the wire, so the exit is polled, not waited for
    while not watch.wait(lambda: watch.meshed(vocab.NODES) or bool(run.exited()), 0.1) and time.monotonic() < ready_by:
        if interrupt is not None and interrupt.is_set():
            raise Interrupted("interrupted before the run started")
        if watch.mismatch:
            node, version = next(iter(watch.mismatch.items()))
            raise RunError(f"{node} speaks wire version {version}; this run speaks {wire.WIRE_VERSION} "
                           "(docs/wire.md)")
    if run.exited():
        if vocab.PLANT not in run.exited() and watch.plant_end is not None:
            # the plant said it aborted, and a peer that heard it ended first: the plant's exit, with the
            # reason in its log (e.g. the robot unreachable), follows at once
            quit_by = time.monotonic() + PLANT_EXIT_WAIT_S
            while vocab.PLANT not in run.exited() and time.monotonic() < quit_by:
                time.sleep(0.02)
        gone = run.exited()
        name = vocab.PLANT if vocab.PLANT in gone else gone[0]
        raise RunError(f"{name} exited with code {run.procs[name].returncode} before it was ready:\n{tail(run.logs[name])}")
    if not watch.meshed(vocab.NODES):
        raise RunError(f"plant/controller not ready within {ready_s:.0f} s "
                       f"(who heard whom: { {n: sorted(h) for n, h in watch.heard.items()} })")


# ------------------------------------------------------------------ supervise


def budget_s(scenario: Scenario) -> float:
    """Wall time a run may take once started: its duration in realtime, 5x in lockstep (which runs faster than
    real time; a hung process is caught sooner, by the silence rule in ``supervise``), plus slack."""
    return scenario.duration_s * (1.0 if scenario.clock == Clock.REALTIME else 5.0) + 60.0


def supervise(run: Launched, *, say: Say = lambda s: None, interrupt: threading.Event | None = None) -> str:
    """Wait for the plant's end; returns the outcome (finished | aborted | interrupted). Stops everything
    before it returns. Ends early, with a problem noted, when ``interrupt`` is set, when the log cannot be
    written (no motion without a recorder), or in lockstep when the wire falls silent for longer than
    ``lockstep_timeout_s`` (a hung process)."""
    sc, watch = run.plan.scenario, run.watch
    outcome = Outcome.FAILED
    try:
        say(f"running {sc.duration_s:g} s ({sc.clock}) ...")
        budget = budget_s(sc)
        deadline = time.monotonic() + budget
        # a dead process gets this long for the plant to notice on its own (watchdog, lockstep timeout)
        grace = (sc.watchdog_limit_ms / 1e3 + 1.0) if sc.clock == Clock.REALTIME else sc.lockstep_timeout_s + 1.0
        died_at: float | None = None
        while watch.plant_end is None and time.monotonic() < deadline:
            watch.wait(lambda: watch.plant_end is not None, 0.05)
            if interrupt is not None and interrupt.is_set():
                run.problems.append("interrupted: stopped on request before the end of the scenario")
                return vocab.INTERRUPTED
            if run.recorder.error is not None:
                run.problems.append(f"the log cannot be written ({run.recorder.error}): the run was stopped")
                return vocab.ABORTED
            silent_s = (time.time_ns() - run.recorder.last_receive_ns) / 1e9
            if sc.clock == Clock.LOCKSTEP and silent_s > sc.lockstep_timeout_s + 1.0:
                run.problems.append(f"nothing on the wire for {silent_s:.1f} s (lockstep_timeout_s "
                                    f"{sc.lockstep_timeout_s:g}): a process hung; the run was stopped")
                return vocab.ABORTED
            gone = run.exited()
            if gone and died_at is None:
                died_at = time.monotonic()
                for n in gone:
                    if run.procs[n].returncode != 0:
                        run.problems.append(f"{n} exited with code {run.procs[n].returncode} mid-run:\n{tail(run.logs[n])}")
            # a plant that exited sent its final status first: give that time to arrive, even under load
            if died_at is not None and time.monotonic() - died_at > (EXIT_TIMEOUT_S if vocab.PLANT in gone else grace):
                break
        if watch.plant_end is None:
            if time.monotonic() >= deadline:
                run.problems.append(f"run did not end within {budget:.0f} s of wall time")
            outcome = vocab.ABORTED
        else:
            outcome = watch.plant_end.state
    finally:
        stop(run)
    return outcome


def stop(run: Launched) -> None:
    """Say stop, reap every process (killing a hung one), let the last samples land, close the log.

    RecorderError when the log could not be written (after everything else is closed)."""
    try:
        run.tell(vocab.STOP)
    except Exception:  # the session may already be gone; the processes are reaped below either way
        pass
    for name, p in run.procs.items():
        try:
            rc = p.wait(EXIT_TIMEOUT_S)
            if rc not in (0, 1) and not any(pr.startswith(name) for pr in run.problems):
                run.problems.append(f"{name} exited with code {rc}:\n{tail(run.logs[name])}")
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            run.problems.append(f"{name} did not exit within {EXIT_TIMEOUT_S:.0f} s of the stop and was killed")
    # an external controller's copy of the key: the run is over
    if run.key_fd is not None:
        os.close(run.key_fd)
        run.key_fd = None
    (run.run_dir / KEY_FILE).unlink(missing_ok=True)
    # every process of the run has exited: once their links to us are closed nothing of theirs is in flight
    # (the usual case, a few ms); with a router in between, or a stranger still linked, wait for silence
    if not wait_unlinked(run.session, UNLINK_WAIT_S):
        run.recorder.wait_idle(0.2, 2.0)  # last in-flight samples reach the recorder
    run.status_sub.undeclare()
    if run.live is not None:
        run.live.close()
    try:
        run.recorder.close()
    finally:
        run.session.close()


# ------------------------------------------------------------------ score


def score(run_dir: Path, log_path: Path, scenario: Scenario, robot: Robot, outcome: str,
          problems: list[str] | None = None, sign_key=None) -> RunResult:
    """Judge a finished run from its log alone, seal the log (signed with ``sign_key`` when given), write
    metrics.json and run.svg."""
    problems = list(problems or [])
    log = read_log(log_path)
    metrics = compute_metrics(log, robot)
    checks = check_log(log, scenario=scenario, robot=robot, metrics=metrics)
    try:
        # metrics, digests (of the read above), outcome (and signature) into the MCAP
        seal_log(log_path, metrics, outcome, sign_key, digests=log.digests)
    except Exception as exc:  # the log stays as recorded; audit will say it is unsealed
        problems.append(f"sealing the log failed: {exc}")
    (run_dir / "metrics.json").write_text(json.dumps(json_safe(metrics), indent=2, sort_keys=True))
    plot_path: Path | None = run_dir / "run.svg"
    try:
        plot_run(log, robot, plot_path)
    except Exception as exc:  # a plot is a convenience; its failure must not hide the run's result
        problems.append(f"plot failed: {exc}")
        plot_path = None
    return RunResult(scenario, run_dir, log_path, outcome, metrics, checks, problems, [e for _, _, e in log.events],
                     plot_path)


# ------------------------------------------------------------------ all four


def run_scenario(
    path: str | Path,
    *,
    plant: str | None = None,
    clock: str | None = None,
    seed: int | None = None,
    out: str | Path = "runs",
    zenoh_config: ZenohConfigs = None,
    say: Say = lambda s: None,
    controller_env: dict | None = None,
    warm: bool = False,
    robot_ip: str | None = None,
    interrupt: threading.Event | None = None,
    sign_key: str | Path | None = None,
    live: tuple[str, int] | None = None,
) -> RunResult:
    """prepare, launch, supervise, score. ``warm``: start the processes from the warm fork server
    (harness.run.warm; a suite's long-lived workers do). ``interrupt`` (set by a signal handler, see harness.cli.main) ends the
    run in order: processes stopped, the log closed, scored and sealed with outcome ``interrupted``. ``live``
    (host, port): show the run in Foxglove as it happens (``launch``)."""
    sign_key = sign_key or os.environ.get(signing.ENV_SIGN_KEY) or None
    private_key = signing.load_private_key(sign_key) if sign_key else None  # a bad key file fails before the run
    plan = prepare(path, plant=plant, clock=clock, seed=seed, out=out, zenoh_config=zenoh_config, robot_ip=robot_ip,
                   say=say)
    if interrupt is not None and interrupt.is_set():
        raise Interrupted("interrupted before the run started")
    run = launch(plan, say=say, controller_env=controller_env, warm=warm, interrupt=interrupt, live=live)
    outcome = supervise(run, say=say, interrupt=interrupt)
    return score(run.run_dir, run.log_path, plan.scenario, plan.robot, outcome, run.problems, private_key)
