"""Suites end to end: real worker processes, real runs; one failing check, one regression, one run that cannot be made."""

from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

from harness.contract.errors import SuiteError
from harness.evaluate.baseline import Baseline, Tolerance, compare
from harness.run.executor import run_suite
from harness.run.suite import load_suite

ROOT = Path(__file__).resolve().parent.parent


def _scenario(tmp: Path, name: str, **fields) -> str:
    data = yaml.safe_load((ROOT / "scenarios/computed_torque.yaml").read_text())
    data.update(name=name, duration_s=1.0, **fields)
    (tmp / f"{name}.yaml").write_text(yaml.safe_dump(data))
    return f"{name}.yaml"


def _suite(tmp: Path, name: str, entries: list) -> Path:
    p = tmp / f"{name}.suite.yaml"
    p.write_text(yaml.safe_dump({"name": name, "scenarios": entries}, sort_keys=False))
    return p


def test_suite_reports_a_failed_check_a_regression_and_a_run_that_could_not_be_made(tmp_path):
    ok = _scenario(tmp_path, "ok")
    tight = _scenario(tmp_path, "tight", checks={"ee_rmse_max_m": 1e-9})  # no controller tracks to a nanometre
    reg = _scenario(tmp_path, "reg")
    far = _scenario(tmp_path, "far", path={"kind": "hypotrochoid", "c": 0.05, "centre": [2.0, 0, 0]})  # out of reach
    baseline = tmp_path / "baseline.json"
    first = run_suite(_suite(tmp_path, "base", [reg]), jobs=1, out=tmp_path / "s1", baseline=baseline, update_baseline=True)
    assert first.passed and baseline.is_file()
    assert "reg" in json.loads(baseline.read_text())["scenarios"]

    # the same scenario with a worse gain is a regression; the suite goes on past the unreachable one
    worse = {"file": reg, "set": {"controller": {"kind": "computed_torque", "kp": 25, "kd": 10}}}
    suite = _suite(tmp_path, "mixed", [ok, tight, worse, far])
    out = tmp_path / "s2"
    cli = subprocess.run([sys.executable, "-m", "harness.cli.main", "suite", str(suite), "--jobs", "2", "--out", str(out),
                          "--baseline", str(baseline)], capture_output=True, text=True, timeout=300)
    assert cli.returncode == 1, cli.stdout + cli.stderr
    assert "[4/4]" in cli.stderr  # live progress: done/total

    # one testsuite per scenario, one testcase per check or criterion with its expected and actual values
    suites = {ts.get("name"): ts for ts in ET.parse(out / "junit.xml").getroot().iter("testsuite")}
    assert set(suites) == {"ok", "tight", "reg", "far"}
    cases = {n: {tc.get("name"): tc for tc in ts.iter("testcase")} for n, ts in suites.items()}
    assert not [tc for tc in cases["ok"].values() if tc.find("failure") is not None or tc.find("error") is not None]
    assert {"commands_finite", "sequence", "ee_rmse", "expectation"} <= set(cases["ok"])
    f = cases["tight"]["ee_rmse"].find("failure")
    assert f is not None and f.get("type") == "CriterionFailure" and "ee_rmse " in f.text
    props = {p.get("name"): p.get("value") for p in cases["tight"]["ee_rmse"].iter("property")}
    assert props["expected"] == "<= 1e-09 m" and props["actual"].endswith(" m") and props["grade"] == "failure"
    assert [n for n, tc in cases["tight"].items() if tc.find("failure") is not None] == ["ee_rmse", "expectation"]
    r = cases["reg"]["baseline"].find("failure")
    assert r is not None and r.get("type") == "Regression" and "regression: ee_rmse_m:" in r.text
    e = cases["far"]["run"].find("error")
    assert e is not None and "reach" in e.text  # the worker's stderr
    assert suites["far"].get("errors") == "1" and suites["tight"].get("failures") == "2"

    page = (out / "index.html").read_text()
    summary = json.loads((out / "summary.json").read_text())
    by_id = {s["id"]: s for s in summary["scenarios"]}
    assert summary["counts"] == {"total": 4, "passed": 1, "failed": 1, "errors": 1, "regressed": 1}
    assert by_id["reg"]["verdict"] == "pass" and "ee_rmse_m" in {g["metric"] for g in by_id["reg"]["regressions"]}
    failed = [c for c in by_id["tight"]["checks"] if not c["passed"]]
    assert [c["name"] for c in failed] == ["ee_rmse"] and failed[0]["limit"] == 1e-9
    assert failed[0]["value"] == pytest.approx(by_id["tight"]["metrics"]["ee_rmse_m"]) and failed[0]["unit"] == "m"
    for label in ("PASS", "FAIL", "REGRESSED", "ERROR", "worse: ee_rmse_m"):
        assert label in page
    thumbs = [line for line in page.split("<img ")[1:]]
    assert len(thumbs) == 3  # every scenario that ran has its plot
    for s in ("ok", "tight", "reg"):
        assert (out / Path(by_id[s]["plot_path"]).relative_to(out.resolve())).is_file()


def test_matrix_expands_to_named_variants_and_bad_entries_are_named(tmp_path):
    base = _scenario(tmp_path, "m")
    suite = _suite(tmp_path, "mx", [{"matrix": {
        "base": base,
        "paths": {"hypo": {"kind": "hypotrochoid", "c": 0.04, "centre": [0.55, 0, 0.25]},
                  "petal": {"kind": "petal", "c": 0.04, "centre": [0.55, 0, 0.25]}},
        "disturbances": {"d0": [], "d1": [{"kind": "actuator_fault", "gain": -0.6, "onset_s": 0.5}],
                         "bad": [{"kind": "actuator_fault", "gain": -3}]},
        "controllers": {"ct": {"kind": "computed_torque"}}}}])
    s = load_suite(suite, tmp_path / "out")
    ids = [j.id for j in s.jobs]
    assert ids == [f"m-{p}-{d}-ct" for p in ("hypo", "petal") for d in ("d0", "d1", "bad")]
    bad = [j for j in s.jobs if j.id.endswith("-bad-ct")]
    assert all(j.error and "disturbances.0.gain" in j.error for j in bad)
    assert all(j.error is None for j in s.jobs if j not in bad)
    v = yaml.safe_load((tmp_path / "out/scenarios/m-petal-d1-ct.yaml").read_text())
    assert v["path"]["kind"] == "petal" and v["disturbances"][0]["kind"] == "actuator_fault" and v["name"] == "m-petal-d1-ct"

    dup = _suite(tmp_path, "dup", [base, base])
    with pytest.raises(SuiteError, match="also comes from"):
        load_suite(dup, tmp_path / "out2")
    with pytest.raises(SuiteError, match="matches no file"):
        load_suite(_suite(tmp_path, "none", ["nope*.yaml"]), tmp_path / "out3")


def test_baseline_tolerances_are_relative_for_errors_and_absolute_for_counts():
    b = Baseline({"s": {"ee_rmse_m": 0.010, "drops": 2}}, {})
    tol = {"ee_rmse_m": Tolerance(rel=0.05), "drops": Tolerance(abs=0)}
    assert compare("s", {"ee_rmse_m": 0.0104, "drops": 2}, b, tol) == []
    worse = compare("s", {"ee_rmse_m": 0.0106, "drops": 3}, b, tol)
    assert [g.metric for g in worse] == ["drops", "ee_rmse_m"]
    assert compare("s", {"ee_rmse_m": 0.001, "drops": 0}, b, tol) == []  # better is not a regression
    assert [g.metric for g in compare("s", {"ee_rmse_m": None, "drops": 2}, b, tol)] == ["ee_rmse_m"]  # lost data is
    assert compare("new", {"ee_rmse_m": 1.0}, b, tol) is None
