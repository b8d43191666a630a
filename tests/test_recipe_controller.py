"""The recipe "How to add a controller" of docs/architecture.md, as written: its module and its entry point added
to a copy of the source, a lockstep run of the new kind, and the log's commands those of the recipe's PD."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import yaml

from _recipe import apply, env_for, recipe, section, source_copy
from conftest import ROOT
from harness.contract.controllers import ENTRY_POINT_GROUP
from harness.log.reader import read_log
from harness.model.dynamics import gravity, pin_robot
from harness.model.robots import load_robot

TITLE = "a controller"
KP, KD = 40.0, 2.0


def _pyproject_block() -> dict:
    """The recipe's ```toml pyproject.toml block, parsed (the lines it adds to the project's pyproject)."""
    block = re.search(r"^```toml pyproject\.toml\n(.*?)^```\n", section(TITLE), re.M | re.S)
    assert block, "the recipe shows no pyproject.toml block"
    return tomllib.loads(block.group(1))


def _install_metadata(root: Path, added: dict) -> None:
    """What ``pip install -e .`` of the copy would write: the project's own metadata with the recipe's entry points
    added, as ``hil_harness-<version>.dist-info`` in the copy. The copy comes first on the path, so its
    distribution is the one importlib.metadata sees under that name (the installed one is shadowed, as a
    reinstall replaces it)."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    groups = {"console_scripts": dict(project.get("scripts", {})),
              **{g: dict(eps) for g, eps in project.get("entry-points", {}).items()}}
    for group, eps in added["project"]["entry-points"].items():
        groups.setdefault(group, {}).update(eps)
    dist = root / f"{project['name'].replace('-', '_')}-{project['version']}.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {project['name']}\nVersion: {project['version']}\n")
    (dist / "entry_points.txt").write_text("".join(
        f"[{g}]\n" + "".join(f"{k} = {v}\n" for k, v in sorted(eps.items())) + "\n" for g, eps in groups.items()))


def test_the_recipe_adds_a_kind_that_runs_from_a_scenario_and_its_commands_are_in_the_log(tmp_path):
    root = source_copy(tmp_path / "src")
    apply(root, recipe(TITLE))
    added = _pyproject_block()
    assert "toy_pd" in added["project"]["entry-points"][ENTRY_POINT_GROUP]
    _install_metadata(root, added)

    base = yaml.safe_load((ROOT / "scenarios" / "computed_torque.yaml").read_text())
    scenario = tmp_path / "toy.yaml"
    scenario.write_text(yaml.safe_dump({**base, "name": "toy", "clock": "lockstep", "duration_s": 1.5, "checks": {},
                                        "controller": {"kind": "toy_pd", "kp": KP, "kd": KD}}))
    out = tmp_path / "runs"
    p = subprocess.run([sys.executable, "-m", "harness.cli.main", "run", str(scenario), "--out", str(out)],
                       cwd=root, env=env_for(root), capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    (run,) = out.glob("toy-*")
    assert yaml.safe_load((run / "scenario.yaml").read_text())["controller"] == {"kind": "toy_pd", "kp": KP, "kd": KD}

    # every command is tau = g(q) + kp (q_ref - q) + kd (dq_ref - dq) of the state it answered and the
    # reference it logged with it: the toy's, not another kind's
    log = read_log(run / "run.mcap")
    cmd, st, ref = log.commands, log.states, log.references
    assert len(cmd) == 150
    at_state = {int(s): i for i, s in enumerate(st.seq)}
    at_ref = {int(s): i for i, s in enumerate(ref.state_seq)}
    pr = pin_robot(load_robot("serial_3r"))
    for seq, tau in zip(cmd.state_seq.tolist(), cmd.effort):
        i, j = at_state[seq], at_ref[seq]
        expected = gravity(pr, st.q[i]) + KP * (ref.q[j] - st.q[i]) + KD * (ref.dq[j] - st.dq[i])
        np.testing.assert_allclose(tau, expected, rtol=0, atol=1e-9, err_msg=f"the command to state {seq}")
