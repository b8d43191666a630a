"""Repeated runs (harness.run.repeat): a pass rate with its Wilson interval, lockstep repeats of one seed proved
identical, and the morning report's FLAKY (harness.present.history.flaky)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import yaml

from harness.cli.main import run_command
from harness.evaluate.results import RepeatResult, wilson_interval
from harness.log.fingerprint import content_digests
from harness.run.executor import run_suite
from harness.run.repeat import repeat_seeds
from harness.run.runner import run_scenario

ROOT = Path(__file__).resolve().parent.parent
HERE = Path(__file__).resolve().parent

# 0.5 s lockstep with 2 % of the states dropped: seeds 2, 3, 4 drop 1, 2 and 1 states (plant_sim.jitter draws them
# from the seed), so with at most one drop allowed exactly the second of three derived seeds fails
FLAKY = {"name": "flaky", "robot": "serial_3r", "clock": "lockstep", "duration_s": 0.5, "seed": 2, "repeat": 3,
         "controller": {"kind": "computed_torque", "kp": 400, "kd": 40},
         "path": {"kind": "hypotrochoid", "c": 0.05, "period_s": 10, "centre": [0.55, 0.0, 0.25], "plane": "xy"},
         "jitter": {"state_drop_probability": 0.02}, "checks": {"drops_max": 1}}


def _write(folder: Path, data: dict, name: str | None = None) -> Path:
    p = folder / f"{name or data['name']}.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def test_the_wilson_interval_and_the_derived_seeds():
    lo, hi = wilson_interval(2, 3)
    assert lo == pytest.approx(0.2077, abs=1e-4) and hi == pytest.approx(0.9385, abs=1e-4)
    assert wilson_interval(3, 3)[0] == pytest.approx(0.4385, abs=1e-4) and wilson_interval(3, 3)[1] == 1.0
    assert wilson_interval(0, 30)[0] == 0.0 and wilson_interval(30, 30)[0] == pytest.approx(0.8865, abs=1e-4)
    assert repeat_seeds(7, 3, "derived") == [7, 8, 9] and repeat_seeds(7, 3, "same") == [7, 7, 7]


def test_a_scenario_that_fails_one_run_in_three_has_that_pass_rate_and_the_report_marks_it_flaky(tmp_path):
    _write(tmp_path, FLAKY)
    suite = tmp_path / "suite.yaml"
    suite.write_text(yaml.safe_dump({"name": "rates", "scenarios": [
        "flaky.yaml", {"file": "flaky.yaml", "id": "flaky-two-thirds", "set": {"min_pass_rate": 0.6}}]}))
    res = run_suite(suite, jobs=2, out=tmp_path / "out", history=tmp_path / "nights")
    by = {r.id: r for r in res.results}
    strict, lenient = by["flaky"], by["flaky-two-thirds"]
    for r in (strict, lenient):
        rep = r.repeat
        assert rep["seeds"] == [2, 3, 4] and rep["runs"] == 3 and rep["passes"] == 2
        assert rep["run_passed"] == [True, False, True]
        lo, hi = rep["interval"]
        assert lo < 2 / 3 < hi and hi - lo > 0.5  # three runs say little, and the report says so
        assert rep["metrics"]["drops"] == {"median": 1.0, "min": 1.0, "max": 2.0}
        assert rep["identical"] is None  # derived seeds: a sample, not a determinism check
        assert r.metrics["drops"] == 1.0  # the medians: what a baseline compares
    assert strict.verdict == "fail" and lenient.verdict == "pass"  # 2/3 against min_pass_rate 1.0 and 0.6
    assert any("drops" in c["name"] and not c["passed"] for c in strict.checks)  # the failing run's checks shown
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert set(summary["flaky"]) == {"flaky", "flaky-two-thirds"}
    assert "2 of 3 passed" in summary["flaky"]["flaky"]
    page = (tmp_path / "out" / "index.html").read_text()
    attention = page.split('<section id="attention">')[1].split("</section>")[0]
    assert 'data-scenario="flaky-two-thirds"><span class="tag">FLAKY (PASS)' in attention  # a pass, but flaky
    assert 'data-scenario="flaky"><span class="tag">FLAKY (FAIL)' in attention
    assert "2/3 passed (67 %, 95 % interval 21-94 %)" in page
    assert 'data-passes="2" data-runs="3"' in page.split('<section id="history">')[1]  # the night's pass rate
    # the runs are in one folder with what judged them
    doc = json.loads((Path(strict.run_dir) / "repeat.json").read_text())
    assert doc["passes"] == 2 and all(Path(d).is_dir() for d in doc["run_dirs"])


def test_lockstep_repeats_of_one_seed_are_proved_identical_and_a_difference_is_found(tmp_path, capsys):
    data = {**FLAKY, "name": "same", "repeat_seeds": "same", "checks": {},
            "disturbances": [{"kind": "sensor_noise", "q_std": 0.001, "onset_s": 0.2},
                             {"kind": "actuator_fault", "gain": -0.3, "onset_s": 0.3}]}
    p = _write(tmp_path, {k: v for k, v in data.items() if k != "repeat"})
    assert run_command(["run", str(p), "--repeat", "3", "--out", str(tmp_path / "runs")]) == 0
    out = capsys.readouterr().out
    assert "3/3 passed" in out and "seed 2 each" in out
    assert "identical        yes" in out
    doc = json.loads(next((tmp_path / "runs").glob("same-x3-*/repeat.json")).read_text())
    assert doc["identical"] is True and doc["seeds"] == [2, 2, 2]
    digests = doc["digests"]
    assert {"state", "command", "reference", "event"} <= set(digests[0]) and digests[0] == digests[1] == digests[2]
    # the check can fail: a run of another seed (other noise, other drops) says something else on the wire
    other = run_scenario(p, seed=3, out=tmp_path / "other")
    theirs = content_digests(other.log_path)
    assert theirs["state"] != digests[0]["state"] and theirs["command"] != digests[0]["command"]
    from harness.contract.scenario import load_scenario

    sc = load_scenario(p)
    first = run_scenario(p, out=tmp_path / "first")
    res = RepeatResult(sc, tmp_path, [2, 2], [first, other], [content_digests(first.log_path), theirs])
    assert res.identical is False and "state" in res.differing and not res.passed
    assert any("not deterministic" in x for x in res.problems)


def test_a_verdict_that_flips_between_nights_is_flaky_unless_its_file_or_baseline_changed(tmp_path, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in (str(HERE), os.environ.get("PYTHONPATH")) if p))
    monkeypatch.syspath_prepend(str(HERE))
    data = {**FLAKY, "name": "gain", "duration_s": 0.3, "jitter": {}, "checks": {"ee_rmse_max_m": 0.002},
            "controller": {"kind": "python", "entry": "env_gain_controller:EnvScaled"}}
    del data["repeat"]
    scenario = _write(tmp_path, data)
    suite = tmp_path / "suite.yaml"
    suite.write_text(yaml.safe_dump({"name": "nights", "scenarios": ["gain.yaml"]}))
    nights = tmp_path / "nights"

    def night(scale: str):
        monkeypatch.setenv("HIL_TEST_SCALE", scale)
        res = run_suite(suite, jobs=1, out=tmp_path / f"out-{len(list(nights.glob('*.json')))}", history=nights)
        page = (res.out / "index.html").read_text()
        return res.results[0], json.loads((res.out / "summary.json").read_text())["flaky"], page

    a, flakes, _ = night("1")
    assert a.verdict == "pass" and a.scenario_digest and not flakes
    c, flakes, page = night("0.5")  # something the scenario does not name made it fail
    assert c.verdict == "fail" and c.scenario_digest == a.scenario_digest
    assert "verdict changed from pass" in flakes["gain"] and "same scenario file and baseline entry" in flakes["gain"]
    assert 'class="tag">FLAKY (FAIL)' in page
    rates = page.split('<section id="history">')[1].split("</section>")[0]
    assert rates.count('data-runs="1"') == 2 and rates.count('data-passes="0"') == 1
    # the scenario's file changed with the verdict: a change, not a flip
    scenario.write_text(yaml.safe_dump({**data, "checks": {"ee_rmse_max_m": 0.5}}, sort_keys=False))
    d, flakes, _ = night("0.5")
    assert d.verdict == "pass" and d.scenario_digest != c.scenario_digest
    assert "gain" in flakes  # the flip between the first nights is still in the window ...
    from harness.present.history import flaky, load_nights

    kept = load_nights(nights, "nights")
    assert flaky(kept[-2:], "gain") == ""  # ... but fail -> pass with the file changed is none
