"""hil search: hypothesis finds a failing command latency for computed torque and shrinks it; real runs throughout."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from harness.contract.errors import SearchError
from harness.run.search import parse_vary

ROOT = Path(__file__).resolve().parent.parent
FIELD = "jitter.command_latency.constant_ms"
MARGIN_MS = 3.0  # below the written value by this much the run must pass: the shrink got near the threshold


def _hil(*args: str, timeout: float = 200) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "harness.cli.main", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def _scenario(tmp: Path, name: str = "ct", **fields) -> Path:
    data = yaml.safe_load((ROOT / "scenarios/computed_torque.yaml").read_text())
    data.update(name=name, duration_s=1.0, **fields)
    p = tmp / f"{name}.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def _latency(path: Path) -> float:
    return yaml.safe_load(path.read_text())["jitter"]["command_latency"]["constant_ms"]


def test_search_finds_a_failing_command_latency_and_shrinks_it_to_near_the_threshold(tmp_path):
    # lockstep applies a command its latency after the state it answers: from ~32 ms (3 periods at 100 Hz) computed
    # torque with kp 400 / kd 40 starts to oscillate; within 1 s that passes a 1 mm RMSE bound, far from 5 mm
    sc = _scenario(tmp_path, checks={"ee_rmse_max_m": 0.001})
    out = tmp_path / "search"
    t0 = time.monotonic()
    cli = _hil("search", str(sc), "--vary", f"{FIELD}=0:60", "--budget", "18", "--out", str(out))
    wall = time.monotonic() - t0
    assert cli.returncode == 1, cli.stdout + cli.stderr
    report = json.loads((out / "search.json").read_text())
    worst_path = Path(report["worst_path"])
    assert str(worst_path) in cli.stdout and worst_path == out / "ct-worst.yaml"
    assert 0 < report["runs"] <= 18 and "[1/18]" in cli.stderr and FIELD in cli.stderr  # progress per run
    first, worst = report["first_failure"]["values"][FIELD], report["worst"]["values"][FIELD]
    assert worst < first  # shrunk
    assert worst == _latency(worst_path) and worst == int(worst)  # hypothesis prefers whole numbers
    assert all(p["verdict"] == "pass" for p in report["points"] if p["values"][FIELD] < worst)
    assert worst_path.read_text().startswith("# Found by hil search")

    run = _hil("run", str(worst_path), "--out", str(tmp_path / "runs"))
    assert run.returncode == 1, run.stdout + run.stderr  # the written scenario fails on its own
    assert "FAIL  ee_rmse" in run.stdout
    lower = yaml.safe_load(worst_path.read_text())
    lower["jitter"]["command_latency"]["constant_ms"] = worst - MARGIN_MS
    lower["name"] = "ct-lower"
    (tmp_path / "lower.yaml").write_text(yaml.safe_dump(lower))
    below = _hil("run", str(tmp_path / "lower.yaml"), "--out", str(tmp_path / "runs"))
    assert below.returncode == 0, below.stdout  # a margin lower passes: the written value is near the threshold
    print(f"search: {report['runs']} runs, {wall:.1f} s; first failure {first} ms, shrunk to {worst} ms")


def test_a_search_on_two_worker_slots_is_the_serial_search_and_finds_the_same_threshold(tmp_path):
    # --jobs 2 runs, beside the point hypothesis asks for, the one it will ask next if the nearest run's verdict
    # holds: the points, their order, verdicts and the shrunk threshold must be the serial search's all the same
    sc = _scenario(tmp_path, checks={"ee_rmse_max_m": 0.001})
    reports, walls = {}, {}
    for how in ([], ["--jobs", "2"]):
        out = tmp_path / ("serial" if not how else "jobs2")
        t0 = time.monotonic()
        cli = _hil("search", str(sc), "--vary", f"{FIELD}=0:60", "--budget", "10", "--out", str(out), *how)
        walls[bool(how)] = time.monotonic() - t0
        assert cli.returncode == 1, cli.stdout + cli.stderr
        reports[bool(how)] = json.loads((out / "search.json").read_text())
    serial, parallel = reports[False], reports[True]
    assert parallel["jobs"] == 2 and serial["jobs"] == 1
    assert [(p["values"], p["verdict"], p["why"]) for p in parallel["points"]] == \
        [(p["values"], p["verdict"], p["why"]) for p in serial["points"]]
    assert parallel["worst"]["values"] == serial["worst"]["values"]
    assert parallel["first_failure"]["values"] == serial["first_failure"]["values"]
    worst = parallel["worst"]
    assert _latency(Path(parallel["worst_path"])) == worst["values"][FIELD]
    assert Path(worst["run_dir"]).parent == Path(worst["scenario_path"]).parent / "runs"  # a worker slot's run
    # every run the search made, ahead of it or not, is a whole log that audits: the runs ahead are no lesser runs
    for p in parallel["points"] + parallel["speculative"]:
        log = Path(p["run_dir"]) / "run.mcap"
        assert log.is_file(), p
    audit = _hil("audit", str(Path(worst["run_dir"]) / "run.mcap"))
    assert audit.returncode == 0, audit.stdout + audit.stderr
    print(f"search budget 10: serial {walls[False]:.1f} s, --jobs 2 {walls[True]:.1f} s, "
          f"{len(parallel['speculative'])} run(s) ahead not asked for")


def test_search_without_a_failure_exits_0_and_bad_input_exits_2_naming_the_flag(tmp_path):
    sc = _scenario(tmp_path)
    out = tmp_path / "calm"
    calm = _hil("search", str(sc), "--vary", f"{FIELD}=0:5", "--budget", "2", "--out", str(out))
    assert calm.returncode == 0, calm.stdout + calm.stderr
    assert "no failing scenario in 2 run(s)" in calm.stdout and not list(out.glob("*-worst.yaml"))

    for vary, msg in [("jitter.comand_latency.constant_ms=0:40", "jitter has no field 'comand_latency'"),
                      (f"{FIELD}=0-40", "neither LOW:HIGH (an interval) nor A,B,... (a choice)"),
                      (f"{FIELD}=a:40", "LOW:HIGH needs two finite numbers"),
                      ("seed=9:1", "HIGH 1 is below LOW 9"),
                      ("seed", "expected FIELD=LOW:HIGH or FIELD=A,B,...")]:
        r = _hil("search", str(sc), "--vary", vary, "--budget", "3", "--out", str(tmp_path / "bad"))
        assert r.returncode == 2 and f"error: --vary {vary!r}: " in r.stderr and msg in r.stderr, r.stderr
        assert "Traceback" not in r.stderr
    help_ = _hil("search", "--help").stdout
    assert "LOW:HIGH" in help_ and "A,B,..." in help_ and f"--vary {FIELD}=0:60" in help_


def test_ranges_read_as_ints_floats_and_yaml_choices():
    assert parse_vary("seed=0:100").kind == "int"
    f = parse_vary(f"{FIELD}=0:40.5")
    assert (f.kind, f.low, f.high) == ("float", 0, 40.5)
    c = parse_vary("controller.kind=computed_torque, koopman_mpc")
    assert c.choices == ["computed_torque", "koopman_mpc"]
    assert parse_vary("controller.kp=100,400.5,true").choices == [100, 400.5, True]
    with pytest.raises(SearchError, match="an empty value"):
        parse_vary("controller.kind=a,,b")
