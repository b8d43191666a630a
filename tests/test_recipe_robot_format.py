"""The recipe "How to add a robot format" of docs/architecture.md, applied as written to a copy of the source.

Without its suffix in the contract, the registry test fails on the copy; with the whole recipe, a ``.chain``
file of a three-joint arm loads, ``hil info`` describes it, a computed-torque run on it finishes and tracks,
and the written arm's mass, inertia and gravity torques are the file's numbers, worked out here by hand.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import yaml

import _recipe

ROOT = _recipe.ROOT
G = 9.81  # the written file's gravity (harness.model.robots.mjcf)
# axes z, y, y: a shoulder that turns the arm about the vertical, two that lift it
JOINTS = [
    {"name": "base_yaw", "axis": [0, 0, 1], "length": 0.4, "mass": 2.0, "range": [-2.8, 2.8], "dq_max": 3.0,
     "tau_max": 40.0},
    {"name": "shoulder", "axis": [0, 1, 0], "length": 0.35, "mass": 1.5, "range": [-2.8, 2.8], "dq_max": 3.0,
     "tau_max": 40.0},
    {"name": "elbow", "axis": [0, 1, 0], "length": 0.25, "mass": 0.8, "range": [-2.5, 2.5], "dq_max": 4.0,
     "tau_max": 15.0},
]
REGISTRY_TEST = str(ROOT / "tests" / "test_robot_formats.py")
READ = """
import json
import numpy as np
from harness.model.dynamics import gravity, mass_matrix, pin_robot
from harness.model.robots import load_robot, mujoco_model
from harness.model.robots.chain import RADIUS
r = load_robot({path!r})
pr, q = pin_robot(r), np.zeros(r.nq)
print(json.dumps({{"joints": list(r.joint_names), "ee": r.ee_frame, "q_min": r.q_min.tolist(),
                  "q_max": r.q_max.tolist(), "dq_max": r.dq_max.tolist(), "tau_max": r.tau_max.tolist(),
                  "mass": float(mujoco_model(r).body_mass.sum()), "g": gravity(pr, q).tolist(),
                  "m00": float(mass_matrix(pr, q)[0, 0]), "radius": RADIUS}}))
"""
RUN = """
import json
from harness.run.runner import run_scenario
res = run_scenario({scenario!r}, out={out!r})
print(json.dumps({{"outcome": res.outcome, "passed": res.passed, "problems": res.problems,
                  "failed": [c.name for c in res.checks if not c.passed], "rmse": res.metrics["ee_rmse_m"],
                  "robot": res.scenario.robot}}))
"""


def registry_test(root) -> subprocess.CompletedProcess:
    """tests/test_robot_formats.py run against the copy."""
    return _recipe.run_in(root, f"import sys, pytest; sys.exit(pytest.main(['-q', '-p', 'no:cacheprovider', "
                                f"{REGISTRY_TEST!r}]))")


def last_json(p: subprocess.CompletedProcess) -> dict:
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_the_recipe_adds_a_chain_format_that_loads_runs_and_has_the_files_dynamics(tmp_path):
    blocks = _recipe.recipe("a robot format")
    root = _recipe.source_copy(tmp_path / "src")
    contract = [b for b in blocks if b.file == "harness/contract/robot_file.py"]
    assert contract, "the recipe puts no suffix in the contract"
    _recipe.apply(root, [b for b in blocks if b not in contract])
    p = registry_test(root)  # a reader no scenario can name
    assert p.returncode != 0 and "test_the_registrys_suffixes_are_the_contracts" in p.stdout, p.stdout
    _recipe.apply(root, contract)
    p = registry_test(root)
    assert p.returncode == 0, p.stdout + p.stderr

    arm = tmp_path / "arms" / "arm.chain"
    arm.parent.mkdir()
    arm.write_text(yaml.safe_dump({"joints": JOINTS}))
    got = last_json(_recipe.run_in(root, READ.format(path=str(arm))))
    assert got["joints"] == [j["name"] for j in JOINTS] and got["ee"] == "tip"
    for key, field in (("q_min", 0), ("q_max", 1)):
        assert got[key] == [j["range"][field] for j in JOINTS]
    assert got["dq_max"] == [j["dq_max"] for j in JOINTS] and got["tau_max"] == [j["tau_max"] for j in JOINTS]
    m, length = [j["mass"] for j in JOINTS], [j["length"] for j in JOINTS]
    assert got["mass"] == sum(m)
    # at q = 0 the arm lies along x: joint 1 (about z) holds no weight, joints 2 and 3 (about y, which turns +x
    # down) hold every rod outboard of them at its middle; g(q) is the torque that holds it, against gravity's
    lever = [0.0, m[1] * length[1] / 2 + m[2] * (length[1] + length[2] / 2), m[2] * length[2] / 2]
    np.testing.assert_allclose(got["g"], [-G * x for x in lever], rtol=1e-9, atol=1e-12)
    # about joint 1's axis: each rod across its own middle, moved out to where that middle is
    middles = np.cumsum(length) - np.array(length) / 2
    r = got["radius"]
    m00 = sum(mi * (3 * r**2 + li**2) / 12 + mi * xi**2 for mi, li, xi in zip(m, length, middles))
    assert abs(got["m00"] - m00) < 1e-9 * m00

    p = subprocess.run([sys.executable, "-m", "harness.cli.main", "info", "--robot", str(arm)], cwd=root,
                       env=_recipe.env_for(root), capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "robot arm: 3 joints, end effector 'tip'" in p.stdout, p.stdout
    assert ("checked    MuJoCo and pinocchio agree on M(q), g(q) and forward dynamics at 4 sample states "
            "(no parser but ours reads chain)") in p.stdout, p.stdout

    data = yaml.safe_load((ROOT / "scenarios" / "computed_torque.yaml").read_text())
    data.update(name="chain_ct", robot="arm.chain", duration_s=1.5,
                path={"kind": "hypotrochoid", "c": "3%", "period_s": 4, "plane": "xy"})
    scenario = arm.parent / "chain_ct.yaml"
    scenario.write_text(yaml.safe_dump(data))
    res = last_json(_recipe.run_in(root, RUN.format(scenario=str(scenario), out=str(tmp_path / "runs"))))
    assert res["outcome"] == "finished" and res["passed"], res
    assert res["robot"] == str(arm) and res["rmse"] < 0.005, res
