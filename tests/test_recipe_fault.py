"""docs/architecture.md's "How to add a fault", applied as written to a copy of the source: the toy kind pushes
the arm in a lockstep run of the sim plant, from its onset, and a push the motors cannot hold is refused by the
feasibility check before the run."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml

import _recipe
from harness.contract import vocabulary as vocab
from harness.log.reader import read_log

BASE = {"robot": "serial_3r", "plant": "sim", "clock": "lockstep", "duration_s": 1.5, "control_rate_hz": 100,
        "seed": 0, "controller": {"kind": "computed_torque", "kp": 400, "kd": 40}, "path": {"kind": "hold"},
        "checks": {}}
ONSET_S = 0.5


def hil_run(root: Path, tmp: Path, name: str, disturbances: list) -> tuple[subprocess.CompletedProcess, Path]:
    """``hil run`` of a scenario in the copy; the run's folder."""
    sc = tmp / f"{name}.yaml"
    sc.write_text(yaml.safe_dump({**BASE, "name": name, "disturbances": disturbances}))
    out = tmp / "runs" / name
    p = subprocess.run([sys.executable, "-m", "harness.cli.main", "run", str(sc), "--out", str(out)], cwd=root,
                       env=_recipe.env_for(root), capture_output=True, text=True, timeout=300)
    return p, out


def test_the_recipe_adds_a_fault_kind_that_pushes_the_arm_and_counts_in_the_feasibility_check(tmp_path):
    root = _recipe.source_copy(tmp_path / "src")
    touched = _recipe.apply(root, _recipe.recipe("a fault"))
    assert {p.relative_to(root).as_posix() for p in touched} == {"harness/contract/scenario.py",
                                                                   "harness/model/faults.py"}

    clean, clean_out = hil_run(root, tmp_path, "clean", [])
    pushed, pushed_out = hil_run(root, tmp_path, "pushed", [
        {"kind": "joint_push", "joints": [0], "torque": 5.0, "onset_s": ONSET_S}])
    assert clean.returncode == 0 and pushed.returncode == 0, pushed.stderr[-2000:] + clean.stderr[-2000:]
    a = read_log(next(clean_out.glob("*/run.mcap")))
    b = read_log(next(pushed_out.glob("*/run.mcap")))
    assert [e.detail for _t, _s, e in b.events if e.kind == vocab.DISTURBANCE_ONSET] == ["joint_push"]
    t = a.states.stamp_ns / 1e9
    assert np.array_equal(b.states.stamp_ns, a.states.stamp_ns)
    before, after = t < ONSET_S - 1e-9, t > ONSET_S + 0.1
    assert np.array_equal(b.states.q[before], a.states.q[before])  # lockstep: the same run until the onset
    dq0 = b.states.q[after, 0] - a.states.q[after, 0]
    assert np.all(dq0 > 1e-4), dq0  # then joint 0 is pushed its way, against the controller holding it

    refused, refused_out = hil_run(root, tmp_path, "refused", [
        {"kind": "joint_push", "joints": [0], "torque": 500.0, "onset_s": ONSET_S}])  # over the 50 Nm joint 0 has
    assert refused.returncode == 2 and "Traceback" not in refused.stderr, refused.stderr[-2000:]
    assert "infeasible" in refused.stderr and "joint joint1 needs" in refused.stderr, refused.stderr[-2000:]
    assert f"at t = {ONSET_S:.2f} s" in refused.stderr, refused.stderr[-2000:]
    assert not any(refused_out.glob("*/run.mcap"))  # refused before anything was made
