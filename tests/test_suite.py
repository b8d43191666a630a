"""Suites end to end: real worker processes, real runs; one failing check, one regression, one run that cannot be made."""

from __future__ import annotations

import json
import re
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


def _cases(junit: Path, job_id: str) -> list[ET.Element]:
    """The testcases of a job: its testsuite's, one per check and criterion."""
    return [tc for ts in ET.parse(junit).getroot().iter("testsuite") if ts.get("name") == job_id
            for tc in ts.iter("testcase")]


def test_sweep_expands_a_product_of_ranges_lists_and_seeded_samples(tmp_path):
    base = _scenario(tmp_path, "sw")
    vary = {"jitter.command_latency.constant_ms": {"start": 0, "stop": 0.3, "step": 0.1, "as": "lat"},  # 0.3 = 3 steps
            "controller.kp": [100, 400],
            "seed": {"random": {"low": 0, "high": 99}, "samples": 3, "seed": 7}}
    suite = _suite(tmp_path, "sw", [{"sweep": {"base": base, "vary": vary, "set": {"duration_s": 0.5}}}])
    s = load_suite(suite, tmp_path / "out")
    assert len(s.jobs) == 4 * 2 * 3 and all(j.error is None for j in s.jobs)
    lats = [0, 0.1, 0.2, 0.3]
    assert s.jobs[0].id.startswith("sw-lat_0-kp_100-seed_") and s.jobs[-1].id.startswith("sw-lat_0.3-kp_400-seed_")
    seeds = sorted({int(j.id.rsplit("_", 1)[1]) for j in s.jobs})
    assert len(seeds) == 3 and all(0 <= x <= 99 for x in seeds)
    for j in s.jobs:
        v = yaml.safe_load(j.scenario_path.read_text())
        assert v["name"] == j.id and v["duration_s"] == 0.5
        assert f"lat_{v['jitter']['command_latency']['constant_ms']:g}" in j.id
        assert v["jitter"]["command_latency"]["constant_ms"] in lats  # 0.3 exactly, not 0.30000000000000004
        assert f"kp_{v['controller']['kp']}" in j.id and v["controller"]["kd"] == 40  # the rest of the mapping kept
        assert j.id.endswith(f"seed_{v['seed']}")
    again = load_suite(suite, tmp_path / "out-again")
    assert [j.id for j in again.jobs] == [j.id for j in s.jobs]  # the same draws every time
    reseeded = _suite(tmp_path, "sw2", [{"sweep": {"base": base, "vary": {
        "seed": {"random": {"low": 0, "high": 99}, "samples": 3, "seed": 8}}}}])
    assert sorted(int(j.id.rsplit("_", 1)[1]) for j in load_suite(reseeded, tmp_path / "o").jobs) != seeds

    choices = _suite(tmp_path, "ch", [{"sweep": {"base": base, "vary": {
        "controller.kind": {"random": {"choices": ["computed_torque", "koopman_mpc"]}, "samples": 6, "as": "ctl"},
        "jitter.state_latency.constant_ms": {"random": {"low": 0.0, "high": 2.5}, "samples": 2}}}}])
    jobs = load_suite(choices, tmp_path / "ch-out").jobs
    assert len(jobs) == 4  # a value drawn twice runs once
    koop = [j for j in jobs if "-ctl_koopman_mpc-" in j.id]
    assert len(koop) == 2 and all("controller.model" in j.error for j in koop)  # a point that does not validate
    assert all(j.error is None for j in jobs if j not in koop)
    assert all(0 <= yaml.safe_load(j.scenario_path.read_text())["jitter"]["state_latency"]["constant_ms"] < 2.5
               for j in jobs)

    bad = _suite(tmp_path, "bad", [base, {"sweep": {"base": base, "vary": {"jitter.comand_latency.constant_ms": [1, 2]}}}])
    cli = subprocess.run([sys.executable, "-m", "harness.cli.main", "suite", str(bad), "--out", str(tmp_path / "b")],
                         capture_output=True, text=True, timeout=120)
    assert cli.returncode == 2 and "Traceback" not in cli.stderr
    assert f"{bad}: scenarios.1: sweep field 'jitter.comand_latency.constant_ms'" in cli.stderr
    assert "jitter has no field 'comand_latency'" in cli.stderr
    for vary, msg in [({"disturbances.0.gain": [1]}, "disturbances is a list of 0"),
                      ({"seed": {"start": 3, "stop": 1, "step": 1}}, "never goes from 3 to 1"),
                      ({"seed": {"start": 0, "stop": 1, "stp": 1}}, "step: Field required"),
                      ({"seed": 3}, "a list, {values: [...]}"),
                      ({"seed": list(range(40)), "controller.kp": list(range(40))}, "more than 1000")]:
        with pytest.raises(SuiteError, match=re.escape(msg)):
            load_suite(_suite(tmp_path, "b2", [{"sweep": {"base": base, "vary": vary}}]), tmp_path / "b2")


def test_a_suite_with_a_sweep_and_a_scenario_that_must_fail_has_a_testcase_per_criterion(tmp_path):
    tracking = {"name": "tracking", "metric": "ee_error", "success": "<= 5 mm", "acceptable": "<= 10 mm"}
    base = _scenario(tmp_path, "ct", checks={}, criteria=[tracking])
    # 40 ms of command latency at 100 Hz destabilises computed torque within 1 s (27 mm RMSE); -1 does not validate
    suite = _suite(tmp_path, "lat", [
        {"sweep": {"base": base, "vary": {"jitter.command_latency.constant_ms": {"values": [0, 40, -1], "as": "lat"}}}},
        {"file": base, "id": "must_fail", "set": {"expect": "failure", "jitter": {"command_latency": {"constant_ms": 40}}}},
    ])
    res = run_suite(suite, jobs=2, out=tmp_path / "out")
    junit = tmp_path / "out/junit.xml"
    ok, bad, invalid, must_fail = (_cases(junit, n) for n in ("ct-lat_0", "ct-lat_40", "ct-lat_-1", "must_fail"))
    assert ok and all(tc.find("failure") is None and tc.find("error") is None for tc in ok)
    for cases in (ok, bad, must_fail):  # one testcase per check and criterion, beside the expectation
        assert {"tracking", "commands_finite", "sequence", "complete", "expectation"} <= {tc.get("name") for tc in cases}
    track = {tc.get("name"): tc for tc in bad}["tracking"]
    props = {p.get("name"): p.get("value") for p in track.iter("property")}
    assert props["expected"] == "<= 5 mm (acceptable <= 10 mm)" and props["grade"] == "failure", props
    assert float(props["actual"].split()[0]) > 0.01 and track.find("failure").get("type") == "CriterionFailure"
    assert invalid and any(tc.find("error") is not None and "constant_ms" in tc.find("error").text for tc in invalid)
    # the same run, expected to fail: its failing criterion is reported, not a JUnit failure; the job passes
    by_name = {tc.get("name"): tc for tc in must_fail}
    assert by_name["tracking"].find("failure") is None and "FAILURE" in by_name["tracking"].find("system-out").text
    assert by_name["expectation"].find("failure") is None
    jobs = {r.id: r for r in res.results}
    assert jobs["must_fail"].ok and jobs["must_fail"].run_verdict == "failure" and not jobs["ct-lat_40"].ok
    assert not res.passed
    summary = json.loads((tmp_path / "out/summary.json").read_text())
    crit = [c for s in summary["scenarios"] if s["id"] == "ct-lat_40" for c in s["checks"] if c["name"] == "tracking"]
    assert crit[0]["expected"] == "<= 5 mm (acceptable <= 10 mm)" and crit[0]["grade"] == "failure"


def test_the_shipped_sweep_suite_expands_to_valid_points(tmp_path):
    jobs = load_suite(ROOT / "scenarios/sweeps.yaml", tmp_path).jobs
    assert [j.id for j in jobs] == [f"computed_torque-lat_{lat}-kg_{kg}" for lat in ("0", "2.5", "5")
                                    for kg in ("0.5", "1", "2")]
    assert all(j.error is None and j.duration_s == 4 for j in jobs)


def test_resume_runs_only_what_the_folder_did_not_finish(tmp_path):
    names = [_scenario(tmp_path, n) for n in ("ra", "rb", "rc")]
    suite = _suite(tmp_path, "res", names)
    out = tmp_path / "out"
    first = run_suite(suite, jobs=2, out=out)
    assert first.passed
    # as if the suite had been cut short: rc never reported, rb an error (errors run again)
    doc = json.loads((out / "summary.json").read_text())
    doc["scenarios"] = [s for s in doc["scenarios"] if s["id"] != "rc"]
    next(s for s in doc["scenarios"] if s["id"] == "rb")["verdict"] = "error"
    (out / "summary.json").write_text(json.dumps(doc))
    before = {s["id"]: s["run_dir"] for s in doc["scenarios"]}
    res = run_suite(suite, jobs=2, resume=out)
    by_id = {r.id: r for r in res.results}
    assert set(by_id) == {"ra", "rb", "rc"} and res.passed and res.resumed_from == str(out)
    assert by_id["ra"].run_dir == before["ra"] and by_id["rb"].run_dir != before["rb"]
    assert len(list((out / "runs").iterdir())) == 5  # 3 + the 2 run again
    with pytest.raises(SuiteError, match="suite 'res'"):
        run_suite(_suite(tmp_path, "other", names[:1]), resume=out)


def test_an_fr3_scenario_without_an_arm_is_refused_before_anything_runs(tmp_path):
    fr3 = {"file": str(ROOT / "scenarios/fr3_hypotrochoid.yaml"), "id": "needs-arm", "set": {"plant": "fr3"}}
    suite = _suite(tmp_path, "arm", [_scenario(tmp_path, "sim1"), fr3])
    with pytest.raises(SuiteError, match=r"1 scenario\(s\) need an fr3 arm \(needs-arm\).*--arm NAME=ROBOT_IP"):
        run_suite(suite, jobs=2, out=tmp_path / "out")
    assert not (tmp_path / "out" / "runs").exists()


def test_a_workers_record_is_read_back_into_the_jobs_result_and_a_job_that_cannot_run_is_an_error(tmp_path):
    from harness.evaluate.results import WorkerResult
    from harness.run.executor import run_job
    from harness.run.suite import Job

    path = tmp_path / _scenario(tmp_path, "one", checks={"ee_rmse_max_m": 1e-9})
    r = run_job(Job("one", path, axes={"path": "p"}), tmp_path / "out")
    written = json.loads((tmp_path / "out/jobs/one.json").read_text())
    w = WorkerResult.from_dict(written)
    assert w.to_dict() == written  # the worker writes the record's fields, nothing else
    assert (r.verdict, r.run_verdict, r.outcome, r.log_path, r.axes) == ("fail", "failure", "finished", w.log_path,
                                                                         {"path": "p"})
    assert r.checks == w.checks and [c["name"] for c in r.failed_checks] == ["ee_rmse"] and r.metrics == w.metrics
    bad = run_job(Job("bad", path, error="the scenario does not validate"), tmp_path / "out")
    assert (bad.verdict, bad.run_verdict, bad.error, bad.expect) == ("error", "error", "the scenario does not validate",
                                                                     "success")
