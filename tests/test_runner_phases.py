"""The runner's phases on their own, without processes: prepare refuses bad input before anything is
written, the watch decides when the run is meshed and over, score judges a log it is handed."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import ROOT, write_wire_log
from harness.contract import vocabulary as vocab
from harness.contract import wire
from harness.contract.errors import ConfigError, PathError, RunError, ScenarioError, exit_status
from harness.contract.scenario import load_scenario
from harness.contract.vocabulary import FinalStatus
from harness.log.reader import read_log
from harness.model.dynamics import ee_position, pin_robot
from harness.model.robots import load_robot
from harness.run.runner import Watch, prepare, score

DEFAULT = ROOT / "scenarios" / "default.yaml"
CT = ROOT / "scenarios" / "computed_torque.yaml"


def _scenario_file(tmp_path: Path, **change) -> Path:
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump({**yaml.safe_load(CT.read_text()), **change}))
    return p


@pytest.mark.parametrize("change, error, says", [
    ({"robot": "ur5"}, ScenarioError, "unknown robot 'ur5'"),
    ({"path": {"kind": "hypotrochoid", "c": 0.05, "centre": [3.0, 0, 0]}}, PathError, "reach"),
    ({"plant": "fr3", "robot": "fr3", "clock": "realtime"}, RunError, "--robot-ip"),
    ({"controller": {"kind": "koopman_mpc", "model": "nowhere.npz"}}, ScenarioError, "controller.model"),
])
def test_prepare_refuses_bad_input_before_anything_is_written(tmp_path, change, error, says):
    out = tmp_path / "runs"
    with pytest.raises(error, match=says) as e:
        prepare(_scenario_file(tmp_path, **change), out=out)
    assert exit_status(e.value) == 2
    assert not out.exists()


def test_prepare_refuses_a_model_file_for_another_robot_before_any_process_starts(tmp_path):
    data = yaml.safe_load((ROOT / "scenarios" / "fr3_hypotrochoid_koopman.yaml").read_text())
    data["controller"]["model"] = str(ROOT / "models" / "3r_momentum.npz")  # a 3R model for the FR3
    p = tmp_path / "wrong.yaml"
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(ScenarioError, match=r"wrong.yaml: field controller: .*3r_momentum.npz.*serial_3r"):
        prepare(p, out=tmp_path / "runs", plant="sim")
    assert not (tmp_path / "runs").exists()


def test_prepare_refuses_a_missing_or_broken_zenoh_config(tmp_path):
    out = tmp_path / "runs"
    with pytest.raises(ConfigError, match="no such file"):
        prepare(CT, out=out, zenoh_config=str(tmp_path / "missing.json5"))
    broken = tmp_path / "broken.json5"
    broken.write_text("{ mode: 'peer', listen: ")
    with pytest.raises(ConfigError, match=str(broken)):
        prepare(CT, out=out, zenoh_config=str(broken))
    assert not out.exists()


def test_prepare_attaches_what_audit_needs(tmp_path):
    plan = prepare(DEFAULT, out=tmp_path / "runs", seed=4)
    names = [n for n, _d, _mt in plan.attachments]
    assert names == ["scenario.yaml", "reference.npz", "model.npz"]  # koopman_mpc's model file rides along
    assert plan.scenario.seed == 4 and plan.plant_module == "plant_sim"
    assert len(plan.reference.t) == plan.scenario.n_steps + 1
    assert dict((n, d) for n, d, _ in plan.attachments)["model.npz"] == Path(plan.scenario.controller.model).read_bytes()
    assert not (tmp_path / "runs").exists()


def test_hil_run_with_a_missing_zenoh_config_is_a_clear_error_and_leaves_no_folder(tmp_path):
    out = tmp_path / "runs"
    r = subprocess.run([sys.executable, "-m", "harness.cli.main", "run", str(CT), "--zenoh-config",
                        str(tmp_path / "missing.json5"), "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "missing.json5: no such file" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


def _status(node: str, state: str, detail: str = "") -> wire.Status:
    return wire.Status(0, node, state, detail=detail)


def test_the_watch_starts_a_run_only_when_every_process_heard_every_other():
    w = Watch()
    w.heard_status(_status(vocab.PLANT, vocab.READY, ""))
    w.heard_status(_status(vocab.CONTROLLER, vocab.READY, vocab.PLANT))
    assert not w.meshed(vocab.NODES)  # the plant has not heard the controller yet
    w.heard_status(_status(vocab.PLANT, vocab.READY, vocab.CONTROLLER))
    assert w.meshed(vocab.NODES)
    w.heard_status(_status(vocab.CONTROLLER, vocab.FINISHED))
    assert w.plant_end is None  # only the plant ends a run
    w.heard_status(_status(vocab.PLANT, vocab.ABORTED, FinalStatus(commands_applied=3).to_json()))
    assert w.plant_end.state == vocab.ABORTED and FinalStatus.from_json(w.plant_end.detail).commands_applied == 3


def test_score_judges_a_handed_log_seals_it_and_writes_its_files(tmp_path):
    sc = load_scenario(CT, {"duration_s": 0.5}, robots=load_robot)
    robot = load_robot(sc.robot)
    pr = pin_robot(robot)
    n = sc.n_steps
    items = []
    for k in range(n):
        t = k * sc.control_period_ns
        q = robot.q_home + 0.01 * k
        ee = ee_position(pr, q) + np.array([0.002, 0.0, 0.0])  # 2 mm off, every state
        z = np.zeros(robot.nq)
        items += [(wire.STATE, k, wire.JointState(t, robot.joint_names, q, z, z)),
                  (wire.COMMAND, k, wire.TorqueCommand(t, k, z)),
                  (wire.REFERENCE, k, wire.Reference(t, k, q, z, z, ee)),
                  (wire.STATUS, k, wire.Status(t, vocab.PLANT, vocab.RUNNING, k, k, t))]
    items.append((wire.STATUS, n, wire.Status(n * sc.control_period_ns, vocab.PLANT, vocab.FINISHED,
                                              detail=FinalStatus(commands_applied=n).to_json())))
    log_path = write_wire_log(tmp_path / "run.mcap", items, scenario=sc)
    res = score(tmp_path, log_path, sc, robot, vocab.FINISHED)
    checks = {c.name: c for c in res.checks}
    assert res.metrics["ee_rmse_m"] == pytest.approx(0.002, abs=1e-9)
    assert checks["ee_rmse"].verdict == "pass" and checks["ee_rmse"].value == pytest.approx(0.002, abs=1e-9)
    assert checks["sequence"].verdict == "pass" and checks["sequence"].value == 0
    assert res.passed and not res.problems
    assert json.loads((tmp_path / "metrics.json").read_text())["paired_states"] == n
    assert res.plot_path is not None and res.plot_path.name == "run.svg" and res.plot_path.stat().st_size > 10_000
    sealed = read_log(log_path)
    assert int(sealed.metadata["seal"][f"count:/hil/arm/{wire.STATE}"]) == n
