"""New arms through collect, train and a run with the defaults: the short version of bench/new_arm.py.

A small arm (the SO-101: five joints, 0.5 m, its jaw locked) and a large one (the Kinova Jaco 2: six joints,
1.1 m) of example-robot-data, a few short excitation runs through the real loop, a short training with every
other option at its default, then the fitness report's closed-loop run and a run on the path sized by the arm (3% of
its reach; on the large arm under 20% of its smallest torque limit). On both, the paper's constant input gain is off the
arm's by more than 2x on some joint (their inertia changes a hundredfold with the pose), so ``hil train``
must say so and keep the pose-scheduled gain. The full-size figures (60 trajectories, 10 s runs, every arm)
are the benchmark's.
"""

from __future__ import annotations

import importlib.metadata
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from controller.koopman.fitness import GAIN_BAND
from controller.koopman.model import load_model
from harness.cli.main import main
from harness.model.dynamics import pin_robot
from harness.model.ik import arm_reach
from harness.model.robots import load_robot
from harness.run.runner import run_scenario

ERD = Path(str(importlib.metadata.distribution("example-robot-data").locate_file(
    "cmeel.prefix/share/example-robot-data/robots")))


# the disturbed run on the large arm only: on the SO-101 a 2 Nm step throws the wrist roll (4e-5 kg m^2) past its
# limit within two periods, which this short training's model does not recover from (225 mm; the benchmark's
# full model does: 8.5 mm)
@pytest.mark.parametrize("arm, urdf, joints, disturbed", [
    ("so101", "so_arm_description/urdf/so101.urdf", 5, False),
    ("kinova", "kinova_description/robots/kinova.urdf", 6, True),
])
def test_an_arm_from_its_urdf_goes_through_collect_train_and_run_with_defaults(arm, urdf, joints, disturbed, tmp_path,
                                                                               capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path(f"{arm}.urdf").write_text((ERD / urdf).read_text())
    # as the README's recipe has it, with fewer and shorter runs and fewer epochs
    assert main(["collect", "--robot", f"{arm}.urdf", "--trajectories", "12", "--steps", "400", "--jobs", "2",
                 "--out", "data"]) == 0
    status = main(["train", "--data", "data", "--model", "momentum", "--out", f"{arm}.npz", "--epochs", "40"])
    printed = capsys.readouterr()
    assert "fitness for control:" in printed.out and "closed loop: EE RMSE" in printed.out, printed.out
    model = load_model(f"{arm}.npz", robot=arm, dt=0.01)
    assert model.m == joints
    fitness = json.loads(Path(f"{arm}.fitness.json").read_text())
    assert status == (0 if fitness["fit"] else 1)
    # the constant gain was unfit, and said why; the file keeps the scheduled one, whose gain is the arm's
    constant = fitness["fallback_from"]
    assert constant["gain"] == "constant" and any("more than a constant gain can follow" in r
                                                  for r in constant["reasons"]), constant
    lo, hi = GAIN_BAND
    assert any(not lo <= g <= hi for g in constant["gain_ratio"])
    assert model.scheduled and fitness["gain"] == "scheduled" and model.meta["gain_fallback_from"] == constant["reasons"]
    np.testing.assert_allclose(fitness["gain_ratio"], 1.0, rtol=1e-6)
    assert "trying the same model with the pose-scheduled gain" in printed.err
    reach = arm_reach(pin_robot(load_robot(f"{arm}.urdf")))[1]
    # it tracks (a diverging loop is a metre off; 60 trajectories of 1000 steps make it FIT: bench/new_arm.md)
    assert fitness["closed_loop"]["ee_rmse_m"] < 0.1 * reach, fitness
    assert main(["info", f"{arm}.npz"]) == 0
    info = capsys.readouterr().out
    assert "input gain scheduled" in info and "because the constant one was unfit" in info, info

    sc = tmp_path / f"{arm}_run.yaml"
    sc.write_text(yaml.safe_dump({
        "name": f"{arm}_run", "robot": f"{arm}.urdf", "duration_s": 4.0,
        "controller": {"kind": "koopman_mpc", "model": f"{arm}.npz"},
        "path": {"kind": "hypotrochoid", "c": "3%", "period_s": 10.0, "plane": "xy"},
        "disturbances": [{"kind": "joint_torque", "torque": "20%", "onset_s": 1.0}] if disturbed else [],
    }))
    res = run_scenario(sc, out=tmp_path / "runs")
    assert res.outcome == "finished" and not res.problems
    assert all(c.passed for c in res.checks if c.name in ("joint_limits", "torque_limits", "commands_finite"))
    assert res.metrics["ee_rmse_m"] < 0.1 * reach, res.metrics["ee_rmse_m"]
