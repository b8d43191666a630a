"""A controller the harness does not start: the runner starts the plant and the recorder, writes connect.json,
and waits; a process of the user's joins with what connect.json says. Here that process is this project's own
controller process, started by hand from connect.json alone."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

from conftest import ROOT
from controller.process import recompute_commands
from harness.contract.errors import RunError
from harness.evaluate.audit import audit_log
from harness.log.reader import read_log
from harness.run.runner import run_scenario

BASE = yaml.safe_load((ROOT / "scenarios" / "computed_torque.yaml").read_text())


def _files(tmp_path: Path, **change) -> tuple[Path, Path]:
    run = tmp_path / "external.yaml"
    run.write_text(yaml.safe_dump({**BASE, "duration_s": 2.0, "controller": {"kind": "external", "external_timeout_s": 30},
                                   **change}))
    mine = tmp_path / "mine.yaml"  # the external controller's own configuration
    mine.write_text(yaml.safe_dump({**BASE, "duration_s": 2.0, **change}))
    return run, mine


def _run_with_external_controller(tmp_path: Path, out: Path) -> tuple[object, dict]:
    run, mine = _files(tmp_path)
    said: list[str] = []
    result: dict = {}
    t = threading.Thread(target=lambda: result.setdefault("r", run_scenario(run, out=out, say=said.append)), daemon=True)
    t.start()
    deadline = time.monotonic() + 60
    connect = None
    while time.monotonic() < deadline and connect is None:
        m = next((re.search(r"to join: (\S+connect\.json)", s) for s in said if "to join" in s), None)
        connect = Path(m.group(1)) if m else None
        time.sleep(0.05)
    assert connect is not None, said
    doc = json.loads(connect.read_text())
    assert Path(doc["key_file"]).stat().st_mode & 0o077 == 0
    ports = [int(e.rsplit(":", 1)[1]) for e in doc["connect"]]
    ctl = subprocess.Popen([sys.executable, "-m", "controller", "--scenario", str(mine), "--reference", doc["reference"],
                            "--ns", doc["namespace"], "--port", str(ports[0]), "--connect-port", str(ports[1]),
                            "--key-file", doc["key_file"]], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    t.join(120)
    assert ctl.wait(20) == 0, ctl.stdout.read()
    assert not Path(doc["key_file"]).exists()  # the run's secret does not outlive the run
    return result["r"], doc


def test_an_external_controller_joins_from_connect_json_and_two_runs_are_byte_identical(tmp_path):
    r1, doc = _run_with_external_controller(tmp_path, tmp_path / "a")
    assert doc["wire_version"] == "1" and doc["node"] == "controller"
    assert r1.passed, [c.line() for c in r1.checks if not c.passed] + r1.problems
    r2, _ = _run_with_external_controller(tmp_path, tmp_path / "b")
    a, b = read_log(r1.log_path), read_log(r2.log_path)
    assert a.states.seq.tolist() == b.states.seq.tolist() and a.states.q.tobytes() == b.states.q.tobytes()
    assert a.states.dq.tobytes() == b.states.dq.tobytes() and a.states.effort.tobytes() == b.states.effort.tobytes()
    assert a.commands.effort.tobytes() == b.commands.effort.tobytes()
    # heard live by the recorder, not also in the controller's batches: each command once, one per state
    assert sorted(a.commands.state_seq.tolist()) == a.states.seq.tolist()
    assert a.references.q.tobytes() == b.references.q.tobytes() and a.references.ee.tobytes() == b.references.ee.tobytes()
    rep = audit_log(r1.log_path, recompute=recompute_commands)
    assert rep.item("commands").verdict == "skip" and "external" in rep.item("commands").detail


def test_no_external_controller_is_a_clear_error_after_its_timeout(tmp_path):
    run, _ = _files(tmp_path, controller={"kind": "external", "external_timeout_s": 2})
    t0 = time.monotonic()
    with pytest.raises(RunError, match="not ready within 2 s"):
        run_scenario(run, out=tmp_path / "runs")
    assert time.monotonic() - t0 < 30


def test_a_controller_of_another_wire_version_is_a_clear_error_on_both_sides(tmp_path):
    """A joiner announcing wire version 0 is refused by the runner; a start of another version is refused by a node."""
    from harness.contract import auth, wire
    from harness.contract import vocabulary as vocab
    from harness.transport.session import open_session

    run, _ = _files(tmp_path)
    said: list[str] = []
    errors: list[BaseException] = []

    def go() -> None:
        try:
            run_scenario(run, out=tmp_path / "runs", say=said.append)
        except BaseException as exc:  # noqa: BLE001 - the test inspects it
            errors.append(exc)

    t = threading.Thread(target=go, daemon=True)
    t.start()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not any("to join" in s for s in said):
        time.sleep(0.05)
    doc = json.loads(Path(re.search(r"to join: (\S+)", next(s for s in said if "to join" in s)).group(1)).read_text())
    key = Path(doc["key_file"]).read_bytes()
    ports = [int(e.rsplit(":", 1)[1]) for e in doc["connect"]]
    s = open_session(ports[0], connect_ports=(ports[1],))
    try:
        pub = s.declare_publisher(wire.key(doc["namespace"], wire.STATUS))
        for i in range(40):
            ready = wire.Status(time.time_ns(), vocab.CONTROLLER, vocab.READY,
                                detail=json.dumps({"wire": "0", "heard": [vocab.PLANT]})).encode()
            pub.put(ready, attachment=auth.signed_attachment(key, wire.key(doc["namespace"], wire.STATUS), i, ready))
            time.sleep(0.05)
            if errors:
                break
        t.join(30)
    finally:
        s.close()
    assert errors and isinstance(errors[0], RunError), errors
    assert "controller speaks wire version 0; this run speaks 1" in str(errors[0])


FOREIGN = ROOT / "examples" / "foreign_controller" / "pd_controller.py"


def _run_with_foreign_controller(tmp_path: Path, out: Path, clock: str) -> object:
    run = tmp_path / f"foreign_{clock}.yaml"
    run.write_text(yaml.safe_dump({**BASE, "duration_s": 2.0, "clock": clock, "watchdog_ms": 200,
                                   "controller": {"kind": "external", "external_timeout_s": 30},
                                   "checks": {"ee_rmse_max_m": 0.02}}))
    said: list[str] = []
    result: dict = {}
    t = threading.Thread(target=lambda: result.setdefault("r", run_scenario(run, out=out, say=said.append)), daemon=True)
    t.start()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not any("to join" in s for s in said):
        time.sleep(0.05)
    connect = re.search(r"to join: (\S+)", next(s for s in said if "to join" in s)).group(1)
    # a fresh interpreter with no path to this project: the example imports only zenoh, rosbags and numpy
    ctl = subprocess.Popen([sys.executable, "-I", str(FOREIGN), connect], stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, cwd=tmp_path)
    t.join(120)
    out_text = ctl.communicate(timeout=20)[0].decode()
    assert ctl.returncode == 0, out_text
    return result["r"]


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_a_controller_written_from_the_wire_doc_alone_passes_a_run(tmp_path, clock):
    import ast

    tree = ast.parse(FOREIGN.read_text())
    imported = {(n.module or "").split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    imported |= {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert imported <= {"__future__", "argparse", "hashlib", "hmac", "json", "struct", "sys", "threading", "time",
                        "numpy", "zenoh", "rosbags"}, imported  # nothing of this project
    r = _run_with_foreign_controller(tmp_path, tmp_path / "runs", clock)
    assert r.passed, [c.line() for c in r.checks if not c.passed] + r.problems
    checks = {c.name: c for c in r.checks}
    assert checks["sequence"].value == 0 and checks["refused"].value == 0 and checks["complete"].value == 0
    if clock == "lockstep":  # plant time: the same run twice gives the same bytes
        r2 = _run_with_foreign_controller(tmp_path, tmp_path / "runs2", clock)
        a, b = read_log(r.log_path), read_log(r2.log_path)
        assert a.states.q.tobytes() == b.states.q.tobytes() and a.commands.effort.tobytes() == b.commands.effort.tobytes()
        assert a.references.ee.tobytes() == b.references.ee.tobytes()


def test_hil_conform_passes_a_conforming_controller_and_names_what_a_broken_one_gets_wrong(tmp_path):
    good = subprocess.run([sys.executable, "-m", "harness.cli.main", "conform", f"{sys.executable} -I {FOREIGN} {{connect}}",
                           "--out", str(tmp_path / "good")], capture_output=True, text=True, timeout=180)
    assert good.returncode == 0, good.stdout + good.stderr
    for rule in ("commands_finite", "torque_limits", "sequence", "answered_once", "complete", "latency", "refused"):
        assert f"PASS  {rule}" in good.stdout, good.stdout
    bad = subprocess.run([sys.executable, "-m", "harness.cli.main", "conform",
                          f"{sys.executable} -I {FOREIGN} {{connect}} --kp nan", "--out", str(tmp_path / "bad")],
                         capture_output=True, text=True, timeout=180)
    assert bad.returncode == 1, bad.stdout + bad.stderr
    assert "FAIL  commands_finite" in bad.stdout and "FAIL  refused" in bad.stdout
