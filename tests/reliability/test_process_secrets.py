"""What the runner holds stays with the runner: the lab's signing key (``$HIL_SIGN_KEY``, the key file, anything
key-like in its environment) never reaches a plant or a controller process, started cold (``python -m``) or
forked warm (``harness.run.warm``, as suites start them); each live child's ``/proc/<pid>/environ`` and open
files are read during the run. And the run key an external controller reads does not outlive its runner,
even one killed with SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

from conftest import ROOT
from harness.log import signing
from harness.log.reader import read_log
from harness.run.runner import run_scenario
from harness.run.warm import stop_warm

CT = ROOT / "scenarios" / "computed_torque.yaml"
HIL = [sys.executable, "-m", "harness.cli.main"]
SENTINEL = "s3cr3t-of-the-runner"  # an unrelated secret in the runner's environment


def _descendants(root: int) -> list[int]:
    parent: dict[int, int] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            parent[int(d)] = int(stat.rsplit(")", 1)[1].split()[1])
    out, todo = [], [root]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p]
        out += kids
        todo += kids
    return out


def _snapshot(pid: int) -> tuple[bytes, dict[int, str]] | None:
    """(environ, fd -> what it points at) of a live process, None once it is gone."""
    try:
        env = Path(f"/proc/{pid}/environ").read_bytes()
        fds = {}
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                fds[int(fd)] = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
        return env, fds
    except OSError:
        return None


@pytest.mark.parametrize("warm", [False, True], ids=["cold", "warm"])
def test_the_signing_key_reaches_no_process_under_test(tmp_path, monkeypatch, warm):
    key, pub = signing.generate_keypair(tmp_path / "lab.key")
    monkeypatch.setenv(signing.ENV_SIGN_KEY, str(key))
    monkeypatch.setenv("AWS_SECRET_ACCESS_KEY", SENTINEL)
    held = os.open(key, os.O_RDONLY)  # a runner that happens to hold the key file open, inheritably
    os.set_inheritable(held, True)
    data = {**yaml.safe_load(CT.read_text()), "duration_s": 1.0, "clock": "realtime"}
    sc = tmp_path / "s.yaml"
    sc.write_text(yaml.safe_dump(data))
    seen: dict[int, tuple[bytes, dict[int, str]]] = {}
    done = threading.Event()

    def watch() -> None:
        while not done.is_set():
            for pid in _descendants(os.getpid()):
                snap = _snapshot(pid)
                if snap is not None and pid not in seen:
                    seen[pid] = snap
            time.sleep(0.02)

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    try:
        r = run_scenario(sc, out=tmp_path / "runs", warm=warm)
    finally:
        done.set()
        t.join(5)
        os.close(held)
        stop_warm()  # this test process goes on without it: later tests count its children
    assert r.passed, r.problems
    assert read_log(r.log_path).metadata["seal"].get("signature")  # the runner still signs with it
    logs = {Path(target).name for _env, fds in seen.values() for fd, target in fds.items() if fd == 1}
    assert {"plant.log", "controller.log"} <= logs, logs  # both processes were looked at while they lived
    for pid, (env, fds) in seen.items():
        names = {kv.split(b"=", 1)[0].decode(errors="replace") for kv in env.split(b"\0") if kv}
        assert signing.ENV_SIGN_KEY not in names and "AWS_SECRET_ACCESS_KEY" not in names, (pid, sorted(names))
        assert str(key).encode() not in env and SENTINEL.encode() not in env, pid
        assert str(key) not in fds.values(), (pid, fds)


def test_a_killed_runner_leaves_no_run_key_behind(tmp_path):
    data = {**yaml.safe_load(CT.read_text()), "duration_s": 2.0,
            "controller": {"kind": "external", "external_timeout_s": 30}}
    sc = tmp_path / "ext.yaml"
    sc.write_text(yaml.safe_dump(data))
    runner = subprocess.Popen([*HIL, "run", str(sc), "--out", str(tmp_path / "runs")], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, cwd=ROOT, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        connect = []
        while not connect and time.monotonic() < deadline and runner.poll() is None:
            connect = list((tmp_path / "runs").glob("*/connect.json"))
            time.sleep(0.05)
        assert connect, "no connect.json"
        time.sleep(0.2)  # written whole
        doc = json.loads(connect[0].read_text())
        run_key = Path(doc["key_file"]).read_bytes()  # what the external controller reads
        assert len(run_key) == 32
        assert Path(doc["key_file"]).stat().st_mode & 0o077 == 0
    finally:
        runner.send_signal(signal.SIGKILL)
        runner.wait(10)
    time.sleep(0.5)
    with pytest.raises(OSError):
        Path(doc["key_file"]).read_bytes()
    left = [p for p in (tmp_path / "runs").rglob("*") if p.is_file() and run_key in p.read_bytes()]
    assert not left, left
