"""docs/architecture.md "How to add a metric", applied as written to a copy of the source: a scenario on the
new metric is judged from the log (against an independent reading of it) and live, where the plant stops the
arm at the first state past the bound."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

import _recipe
from harness.contract import vocabulary as vocab
from harness.contract.errors import ScenarioError
from harness.contract.scenario import parse_scenario
from harness.log.reader import read_log
from harness.model.robots import load_robot

BASE = {**yaml.safe_load((_recipe.ROOT / "scenarios/computed_torque.yaml").read_text()), "checks": {},
        "duration_s": 1.5, "disturbances": [{"kind": "joint_torque", "torque": 8.0, "onset_s": 0.7}]}
STOP_STATES = 20  # the sim plant's 0.2 s of a stopped arm at 100 Hz

RUN = """
import json
from harness.run.runner import run_scenario
r = run_scenario({path!r}, out={out!r})
print(json.dumps({{"outcome": r.outcome, "log": str(r.log_path), "verdict": r.verdict,
                  "checks": {{c.name: c.as_dict() for c in r.checks}}}}))
"""


def joint_error_sum(log) -> tuple[np.ndarray, np.ndarray]:
    """(run time, sum over joints of |q - q_ref|) of each state a reference answered, paired by seq here."""
    ref = {int(s): j for j, s in enumerate(log.references.state_seq)}
    t0 = int(log.states.stamp_ns.min())
    rows = [(i, ref[int(s)]) for i, s in enumerate(log.states.seq) if int(s) in ref]
    t = np.array([(int(log.states.stamp_ns[i]) - t0) / 1e9 for i, _j in rows])
    e = np.array([np.abs(log.states.q[i] - log.references.q[j]).sum() for i, j in rows])
    return t, e


def _scenario(tmp_path, name: str, criteria: list[dict]):
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump({**BASE, "name": name, "criteria": criteria}, sort_keys=False))
    return p


def _run(root, path) -> dict:
    """The scenario run with the copy's code (its plant and controller processes too)."""
    p = _recipe.run_in(root, RUN.format(path=str(path), out=str(path.parent / "runs")), timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def copy(tmp_path_factory):
    root = _recipe.source_copy(tmp_path_factory.mktemp("recipe_metric"))
    _recipe.apply(root, _recipe.recipe("a metric"))
    return root


def test_without_the_recipe_the_metric_is_refused():
    with pytest.raises(ScenarioError, match="criteria.0.metric"):
        parse_scenario(yaml.safe_dump({**BASE, "name": "unknown", "criteria": [
            {"metric": "joint_error_sum", "success": "<= 1 rad"}]}), robots=load_robot)


def test_the_new_metric_is_judged_from_the_log_and_live(copy, tmp_path):
    free = _scenario(tmp_path, "free", [{"name": "sum_rms", "metric": "joint_error_sum", "reduce": "rms",
                                         "success": "<= 180 deg"}])
    r = _run(copy, free)
    assert r["outcome"] == vocab.FINISHED, r
    t, e = joint_error_sum(read_log(r["log"]))
    judged = r["checks"]["sum_rms"]
    assert judged["value"] == pytest.approx(np.sqrt(np.mean(e**2)), rel=1e-12) and judged["unit"] == "rad"
    assert judged["grade"] == "success" and "deg" in judged["detail"]  # shown in the bound's unit

    # a bound the pushed arm crosses after the push and before its worst: the plant must stop it there
    bound = float(e[t < 0.7].max() + e.max()) / 2
    crossing = int(np.flatnonzero(e > bound)[0])
    assert t[crossing] >= 0.7 and crossing < len(e) - STOP_STATES
    cut = _scenario(tmp_path, "cut", [{"name": "sum_cap", "metric": "joint_error_sum", "reduce": "max",
                                       "success": f"<= {bound!r} rad", "terminate_on_failure": True}])
    r = _run(copy, cut)
    log = read_log(r["log"])
    stops = [ev for _t, _s, ev in log.events if ev.kind == vocab.CRITERION_FAILED]
    assert r["outcome"] == vocab.ABORTED and len(stops) == 1 and stops[0].detail.startswith("sum_cap: joint_error_sum")
    assert log.states.seq.tolist() == list(range(crossing + 1 + STOP_STATES))  # stopped at that state, not later
    judged = r["checks"]["sum_cap"]
    assert judged["grade"] == "failure" and judged["at_s"] == pytest.approx(t[crossing]) and r["verdict"] == "failure"
