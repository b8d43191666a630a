"""A new arm through collect, train and a run with the defaults: the short version of bench/new_arm.py.

The panda of example-robot-data (fingers locked), a few short excitation runs through the real loop,
a short training with every other option at its default, then the fitness report's closed-loop run and a
disturbed run. The full-size figures (60 trajectories, 10 s runs, three arms) are the benchmark's.
"""

from __future__ import annotations

import importlib.metadata
import json
from pathlib import Path

import numpy as np
import yaml

from controller.koopman.fitness import GAIN_BAND
from controller.koopman.model import load_model
from harness.cli.main import main
from harness.run.runner import run_scenario

PANDA = Path(str(importlib.metadata.distribution("example-robot-data").locate_file(
    "cmeel.prefix/share/example-robot-data/robots"))) / "panda_description/urdf/panda.urdf"


def test_a_urdf_arm_goes_through_collect_train_and_run_with_defaults(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("panda.urdf").write_text(PANDA.read_text())
    # as the README's recipe has it, with fewer and shorter runs and fewer epochs
    assert main(["collect", "--robot", "panda.urdf", "--trajectories", "12", "--steps", "400", "--jobs", "2",
                 "--out", "data"]) == 0
    status = main(["train", "--data", "data", "--model", "momentum", "--out", "panda.npz", "--epochs", "40"])
    printed = capsys.readouterr().out
    assert "fitness for control:" in printed and "closed loop: EE RMSE" in printed, printed
    model = load_model("panda.npz", robot="panda", dt=0.01)
    assert model.m == 7  # the arm's joints; the fingers are locked
    fitness = json.loads(Path("panda.fitness.json").read_text())
    assert status == (0 if fitness["fit"] else 1)
    # the default gain prior puts the model's input gain on the arm's, joint by joint
    assert np.all((np.array(fitness["gain_ratio"]) > GAIN_BAND[0]) & (np.array(fitness["gain_ratio"]) < GAIN_BAND[1]))
    assert fitness["closed_loop"]["ee_rmse_m"] < 0.03, fitness  # it tracks (a diverging loop is ~1 m off)

    sc = tmp_path / "panda_d2.yaml"
    sc.write_text(yaml.safe_dump({
        "name": "panda_d2", "robot": "panda.urdf", "duration_s": 4.0,
        "controller": {"kind": "koopman_mpc", "model": "panda.npz"},
        "path": {"kind": "hypotrochoid", "c": 0.03, "period_s": 10.0, "plane": "xy"},
        "disturbances": [{"kind": "joint_torque", "torque": 10.0, "onset_s": 1.0}],
    }))
    res = run_scenario(sc, out=tmp_path / "runs")
    assert res.outcome == "finished" and not res.problems
    assert all(c.passed for c in res.checks if c.name in ("joint_limits", "torque_limits", "commands_finite"))
    assert res.metrics["ee_rmse_m"] < 0.03, res.metrics["ee_rmse_m"]
