"""Suites on Dask distributed, with real processes on loopback: a ``dask scheduler`` and ``hil worker``s.

The scheduler allows one failure per task (``allowed-failures=1``), so a job whose worker dies runs once more
elsewhere and a second death is an error, not a loop.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

from fr3_bridge.emulator_process import Emulator
from harness.contract.errors import ClusterError
from harness.run.cluster import ClusterRun
from harness.run.executor import run_suite
from harness.transport.session import free_port

ROOT = Path(__file__).resolve().parent.parent
HIL = [sys.executable, "-m", "harness.cli.main"]


class LoopbackCluster:
    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.port = free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.workers: dict[str, subprocess.Popen] = {}
        env = {**os.environ, "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "1"}
        with open(tmp / f"scheduler-{self.port}.log", "wb") as log:
            self.scheduler = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host",
                                               "127.0.0.1", "--port", str(self.port), "--no-dashboard"], stdout=log,
                                              stderr=subprocess.STDOUT, env=env)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.5):
                    return
            except OSError:
                time.sleep(0.1)
        raise AssertionError("the scheduler did not listen within 30 s")

    def worker(self, name: str, *arms: str) -> subprocess.Popen:
        log = self.tmp / f"worker-{name}.log"
        with open(log, "wb") as f:
            p = subprocess.Popen([*HIL, "worker", "--scheduler", self.address, "--name", name,
                                  *(f"--arm={a}" for a in arms)], stdout=f, stderr=subprocess.STDOUT)
        self.workers[name] = p
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if b"Registered to" in log.read_bytes():
                return p
            assert p.poll() is None, log.read_text()
            time.sleep(0.1)
        raise AssertionError(f"worker {name} did not register: {log.read_text()}")

    def close(self) -> None:
        for p in [*self.workers.values(), self.scheduler]:
            if p.poll() is None:
                p.kill()
            p.wait()


@pytest.fixture
def cluster(tmp_path):
    c = LoopbackCluster(tmp_path)
    yield c
    c.close()


def _suite(tmp: Path, name: str, duration_s: float, extra: list | None = None) -> Path:
    entries = [{"matrix": {
        "base": str(ROOT / "scenarios/computed_torque.yaml"),
        "paths": {"hypo": {"kind": "hypotrochoid", "c": 0.05, "period_s": 10, "centre": [0.55, 0, 0.25], "plane": "xy"},
                  "petal": {"kind": "petal", "c": 0.05, "period_s": 10, "centre": [0.55, 0, 0.25], "plane": "xy"}},
        "disturbances": {"d0": [], "d1": [{"kind": "actuator_fault", "gain": -0.6, "onset_s": 0.5}]},
        "controllers": {"ct": {"kind": "computed_torque", "kp": 400, "kd": 40}},
        "set": {"duration_s": duration_s}}}, *(extra or [])]
    p = tmp / f"{name}.suite.yaml"
    p.write_text(yaml.safe_dump({"name": name, "scenarios": entries}, sort_keys=False))
    return p


def _summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def _submit(suite: Path, cluster, out: Path) -> subprocess.Popen:
    """``hil suite SUITE --cluster`` in the background, its output captured."""
    return subprocess.Popen([*HIL, "suite", str(suite), "--cluster", cluster.address, "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _by_id(out: Path) -> dict[str, dict]:
    return {s["id"]: s for s in _summary(out)["scenarios"]}


def test_two_workers_give_the_verdicts_and_lockstep_metrics_of_local_jobs(tmp_path, cluster):
    cluster.worker("w1")
    cluster.worker("w2")
    suite = _suite(tmp_path, "same", 2.0)
    local = run_suite(suite, jobs=2, out=tmp_path / "local")
    cli = subprocess.run([*HIL, "suite", str(suite), "--cluster", cluster.address, "--out", str(tmp_path / "dask")],
                         capture_output=True, text=True, timeout=300)
    assert cli.returncode == (0 if local.passed else 1), cli.stderr
    assert f"on {cluster.address}" in cli.stdout
    remote = _by_id(tmp_path / "dask")
    assert set(remote) == {r.id for r in local.results} and len(remote) == 4
    for r in local.results:
        d = remote[r.id]
        assert (d["verdict"], d["run_verdict"], d["outcome"]) == (r.verdict, r.run_verdict, r.outcome)
        assert d["metrics"] == r.metrics  # lockstep: the same numbers, bit for bit
        assert d["attempts"] == 1 and d["worker"] in {"w1", "w2"}
        # the run folder came back: it is under the suite's output, not the worker's temporary folder
        run_dir = Path(d["run_dir"])
        assert run_dir.parent == (tmp_path / "dask" / "runs").resolve()
        assert (run_dir / "run.mcap").is_file() and Path(d["plot_path"]).is_file()
        assert (tmp_path / "dask" / "jobs" / f"{r.id}.stderr.txt").is_file()
    assert {d["worker"] for d in remote.values()} == {"w1", "w2"}
    page = (tmp_path / "dask" / "index.html").read_text()
    assert "on w1" in page and "on w2" in page and cluster.address in page


def test_bad_cluster_input_is_a_one_line_error(tmp_path, cluster):
    suite = _suite(tmp_path, "bad", 1.0)
    port = free_port()
    for args, says in ([["--cluster", f"tcp://127.0.0.1:{port}"], "cannot reach the Dask scheduler"],
                       [["--cluster", "nonsense"], "expected tcp://HOST:PORT"],
                       [["--arm", "fr3"], "expected NAME=ROBOT_IP"],
                       [["--resume", str(tmp_path / "nope")], "no such folder"]):
        r = subprocess.run([*HIL, "suite", str(suite), *args], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and says in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    w = subprocess.run([*HIL, "worker", "--scheduler", cluster.address, "--arm", "ur5=10.0.0.2"], capture_output=True,
                       text=True, timeout=60)
    assert w.returncode == 2 and "NAME one of fr3" in w.stderr
    w = subprocess.run([*HIL, "worker", "--scheduler", f"tcp://127.0.0.1:{port}"], capture_output=True, text=True,
                       timeout=60)
    assert w.returncode == 2 and "cannot reach the Dask scheduler" in w.stderr


def test_the_fr3_scenario_runs_on_the_worker_that_owns_the_arm(tmp_path, cluster):
    cluster.worker("sim-only")
    fr3 = {"file": str(ROOT / "scenarios/fr3_hypotrochoid.yaml"), "id": "on-the-arm",
           "set": {"plant": "fr3", "duration_s": 2.0}}
    sim = {"file": str(ROOT / "scenarios/computed_torque.yaml"), "id": "in-sim", "set": {"duration_s": 1.0}}
    p = tmp_path / "mixed.suite.yaml"
    p.write_text(yaml.safe_dump({"name": "mixed", "scenarios": [sim, fr3]}, sort_keys=False))

    # no worker owns an arm yet: refused before anything runs, naming the scenario and what is missing
    early = subprocess.run([*HIL, "suite", str(p), "--cluster", cluster.address, "--out", str(tmp_path / "early")],
                           capture_output=True, text=True, timeout=120)
    assert early.returncode == 2, early.stderr
    assert "on-the-arm" in early.stderr and "fr3 arm" in early.stderr and "--arm" in early.stderr
    assert not (tmp_path / "early" / "runs").exists()

    emu = Emulator(tmp_path / "franka-sim.log", comm_constraints=False)
    try:
        cluster.worker("arm-owner", f"fr3={emu.ip}")
        r = subprocess.run([*HIL, "suite", str(p), "--cluster", cluster.address, "--out", str(tmp_path / "out")],
                           capture_output=True, text=True, timeout=300)
        # and without a cluster: this machine's --arm, the same ArmPool
        here = run_suite(p, jobs=2, out=tmp_path / "here", arms={"fr3": [emu.ip]})
    finally:
        emu.stop()
    assert {x.id: x.outcome for x in here.results} == {"in-sim": "finished", "on-the-arm": "finished"}
    assert r.returncode in (0, 1), r.stdout + r.stderr
    by_id = _by_id(tmp_path / "out")
    assert by_id["on-the-arm"]["worker"] == "arm-owner"
    assert by_id["on-the-arm"]["verdict"] != "error" and by_id["on-the-arm"]["outcome"] == "finished", by_id["on-the-arm"]
    assert by_id["in-sim"]["verdict"] == "pass"
    # finished on plant fr3: the bridge drove the emulator, whose random 127.x address only the worker's --arm named
    assert "motion_finished" in (Path(by_id["on-the-arm"]["run_dir"]) / "plant.log").read_text()


def _job_running_under(pid: int) -> int | None:
    """A suite job's worker process (python -m harness.run.worker) whose parent is ``pid``."""
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            if b"harness.run.worker" in (d / "cmdline").read_bytes():
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
                if ppid == pid:
                    return int(d.name)
        except (OSError, ValueError, IndexError):
            continue
    return None


def test_a_worker_killed_mid_suite_loses_no_scenario_and_the_report_marks_the_retry(tmp_path, cluster):
    w1 = cluster.worker("w1")
    cluster.worker("w2")
    suite = _suite(tmp_path, "killed", 4.0)
    out = tmp_path / "out"
    s = _submit(suite, cluster, out)
    deadline = time.monotonic() + 60
    job = None
    while job is None and time.monotonic() < deadline:
        job = _job_running_under(w1.pid)
        time.sleep(0.2)
    assert job is not None, "w1 never ran a job"
    time.sleep(1.0)  # well into the run
    os.kill(w1.pid, signal.SIGKILL)
    stdout, stderr = s.communicate(timeout=300)
    assert s.returncode in (0, 1), stdout + stderr
    by_id = _by_id(out)
    assert len(by_id) == 4 and not [i for i, d in by_id.items() if d["verdict"] == "error"], stdout
    retried = [d for d in by_id.values() if d["attempts"] == 2]
    assert retried and all(d["worker"] == "w2" for d in retried), by_id
    assert all(Path(d["run_dir"], "run.mcap").is_file() for d in by_id.values())
    assert "RETRIED: attempt 2" in (out / "index.html").read_text()
    assert "RETRY" in stdout
    props = {ts.get("name"): {p.get("name"): p.get("value") for p in ts.find("properties")}
             for ts in ET.parse(out / "junit.xml").getroot().iter("testsuite")}
    assert {props[d["id"]]["attempts"] for d in retried} == {"2"}
    # the killed worker's job did not outlive it (the kernel's parent-death signal stopped it)
    deadline = time.monotonic() + 30
    while Path(f"/proc/{job}").exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not Path(f"/proc/{job}").exists() or b"harness.run.worker" not in Path(f"/proc/{job}/cmdline").read_bytes()


def test_the_scheduler_gone_keeps_what_finished_and_resume_runs_the_rest(tmp_path, cluster):
    cluster.worker("w1")
    suite = _suite(tmp_path, "lost", 2.0)
    out = tmp_path / "out"
    s = _submit(suite, cluster, out)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if (out / "summary.json").is_file() and _summary(out)["scenarios"]:
            break
        time.sleep(0.2)
    cluster.scheduler.kill()
    stdout, stderr = s.communicate(timeout=120)
    assert s.returncode == 2, stdout + stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("error: lost the Dask scheduler") and f"--resume {out}" in last and "Traceback" not in stderr
    kept = _by_id(out)
    summary = _summary(out)
    assert summary["lost"] and 1 <= len(kept) < 4 and summary["not_run"] == 4 - len(kept)
    assert "INCOMPLETE" in (out / "index.html").read_text()

    again = LoopbackCluster(tmp_path)  # a new scheduler, as after a restart
    try:
        again.worker("w9")
        r = subprocess.run([*HIL, "suite", str(suite), "--resume", str(out), "--cluster", again.address],
                           capture_output=True, text=True, timeout=300)
    finally:
        again.close()
    assert r.returncode in (0, 1), r.stdout + r.stderr
    assert f"{4 - len(kept)} scenario(s), {len(kept)} kept from {out}" in r.stderr
    done = _by_id(out)
    assert len(done) == 4 and not _summary(out)["lost"]
    for i, d in kept.items():  # what had finished was not run again
        assert done[i]["run_dir"] == d["run_dir"] and done[i]["worker"] == "w1"
    assert {d["worker"] for i, d in done.items() if i not in kept} == {"w9"}


def test_a_signal_stops_a_cluster_suite_in_order(tmp_path, cluster):
    cluster.worker("w1")
    base = yaml.safe_load((ROOT / "scenarios/computed_torque.yaml").read_text())
    entries = []
    for name, fields in (("quick", {"duration_s": 0.5}), ("slow", {"clock": "realtime", "duration_s": 40.0}),
                         *((f"later{i}", {"duration_s": 0.5}) for i in range(3))):
        (tmp_path / f"{name}.yaml").write_text(yaml.safe_dump({**base, "name": name, "watchdog_ms": 500, **fields}))
        entries.append(f"{name}.yaml")
    suite = tmp_path / "stop.suite.yaml"
    suite.write_text(yaml.safe_dump({"name": "stopme", "scenarios": entries}))
    out = tmp_path / "out"
    p = _submit(suite, cluster, out)
    deadline = time.monotonic() + 120
    # the worker is on this machine: its temporary run folder shows when the slow run is going
    while time.monotonic() < deadline and not list(Path(tempfile.gettempdir()).glob("hil-job-*/runs/slow-*/run.mcap")):
        time.sleep(0.2)
    time.sleep(1.5)
    t0 = time.monotonic()
    p.send_signal(signal.SIGTERM)
    stdout, stderr = p.communicate(timeout=60)
    assert time.monotonic() - t0 < 30  # not the 40 s scenario, nor the three after it
    assert p.returncode == 143, stdout + stderr
    summary = _summary(out)
    by_id = {s["id"]: s for s in summary["scenarios"]}
    assert summary["interrupted"] is True and by_id["quick"]["verdict"] == "pass"
    assert by_id["slow"]["verdict"] == "error" and "interrupted" in by_id["slow"]["error"], by_id
    # Dask need not start jobs in the suite's order: each later one either ran to its end or never started
    later = [by_id[f"later{i}"] for i in range(3) if f"later{i}" in by_id]
    assert all(d["verdict"] == "pass" for d in later), later
    assert summary["not_run"] == 3 - len(later) and len(later) < 3


def test_a_suite_whose_last_worker_died_gives_up_and_keeps_what_finished(tmp_path, cluster):
    w1 = cluster.worker("w1")
    out = tmp_path / "out"

    def kill_after_the_first() -> None:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if (out / "summary.json").is_file() and _summary(out)["scenarios"]:
                os.kill(w1.pid, signal.SIGKILL)
                return
            time.sleep(0.2)

    killer = threading.Thread(target=kill_after_the_first, daemon=True)
    killer.start()
    t0 = time.monotonic()
    with pytest.raises(ClusterError, match=r"no worker has been connected .* for 3 s; 1 of 4 .* --resume"):
        run_suite(_suite(tmp_path, "alone", 2.0), out=out, cluster=ClusterRun(cluster.address, no_workers_s=3.0))
    assert time.monotonic() - t0 < 90
    summary = _summary(out)
    assert len(summary["scenarios"]) == 1 and summary["not_run"] == 3 and "no worker" in summary["lost"]
