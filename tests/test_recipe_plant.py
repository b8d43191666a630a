"""docs/architecture.md "How to add a plant", tried as written: a toy plant added to a copy of the source runs a
scenario through hil run, and its logged states are the toy's dynamics under the controller's torques."""

from __future__ import annotations

import numpy as np
import yaml

import _recipe
from harness.log.reader import read_log


def test_the_plant_recipe_makes_a_plant_that_runs_a_scenario(tmp_path):
    root = _recipe.source_copy(tmp_path / "src")
    touched = _recipe.apply(root, _recipe.recipe("a plant"))
    assert {p.relative_to(root).as_posix() for p in touched} == {"harness/contract/plants.py", "plant_toy/__main__.py"}
    base = yaml.safe_load((_recipe.ROOT / "scenarios" / "computed_torque.yaml").read_text())
    scenario = tmp_path / "toy.yaml"
    scenario.write_text(yaml.safe_dump({**base, "name": "toy", "plant": "toy", "duration_s": 1.0, "checks": {}},
                                       sort_keys=False))
    run = _recipe.run_in(root, "import sys; from harness.cli.main import main; "
                         f"sys.exit(main(['run', {str(scenario)!r}, '--out', {str(tmp_path / 'runs')!r}]))")
    assert run.returncode == 0, run.stdout + run.stderr
    assert "toy plant" in run.stdout and "starting plant (plant_toy)" in run.stderr
    (log_path,) = (tmp_path / "runs").glob("toy-*/run.mcap")
    log = read_log(log_path)
    q, dq, tau = log.states.q, log.states.dq, log.states.effort
    assert len(q) == 100
    # ddq = tau, one explicit Euler step per control period; each state carries the torque in force
    rate = 100.0
    assert np.allclose(dq[1:], dq[:-1] + tau[1:] / rate, atol=1e-12)
    assert np.allclose(q[1:], q[:-1] + dq[1:] / rate, atol=1e-12)
    assert np.abs(tau[1:]).max() > 0.1  # the controller did drive it
    for rule in ("complete", "refused", "sequence", "answered_once"):  # every state answered, nothing refused
        assert f"check PASS  {rule} " in run.stdout, run.stdout
