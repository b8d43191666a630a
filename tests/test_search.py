"""hil search: hypothesis finds a failing command latency for computed torque and shrinks it, here or on the suite's
executors (worker slots, Dask workers) alike; real runs throughout."""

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


def test_search_shrinks_to_the_threshold_and_on_worker_slots_or_dask_workers_is_the_same_search(tmp_path):
    # lockstep applies a command its latency after the state it answers: from ~32 ms (3 periods at 100 Hz) computed
    # torque with kp 400 / kd 40 starts to oscillate; within 1 s that passes a 1 mm RMSE bound, far from 5 mm.
    # Within 20..40 ms hypothesis reaches the threshold (a whole millisecond that fails, the one below passing) well
    # inside the budget. --jobs 2 runs, beside the point hypothesis asks for, the one it will ask next if the nearest
    # run's verdict holds; --cluster does so on two Dask workers: the points, their order, their verdicts and the
    # threshold must be the serial search's all the same.
    from tests.test_cluster import LoopbackCluster

    sc = _scenario(tmp_path, checks={"ee_rmse_max_m": 0.001})
    cluster = LoopbackCluster(tmp_path)
    clis, reports, walls = {}, {}, {}
    try:
        for way, how in (("serial", []), ("jobs2", ["--jobs", "2"]), ("dask", ["--cluster", cluster.address])):
            if way == "dask":
                cluster.worker("w1")
                cluster.worker("w2")
            t0 = time.monotonic()
            clis[way] = _hil("search", str(sc), "--vary", f"{FIELD}=20:40", "--budget", "10", "--out",
                             str(tmp_path / way), *how)
            walls[way] = time.monotonic() - t0
            assert clis[way].returncode == 1, clis[way].stdout + clis[way].stderr
            reports[way] = json.loads((tmp_path / way / "search.json").read_text())
    finally:
        cluster.close()

    serial, cli = reports["serial"], clis["serial"]
    worst_path = Path(serial["worst_path"])
    assert str(worst_path) in cli.stdout and worst_path == tmp_path / "serial" / "ct-worst.yaml"
    assert 0 < serial["runs"] < 10 and "[1/10]" in cli.stderr and FIELD in cli.stderr  # hypothesis ended, not the budget
    first, worst = serial["first_failure"]["values"][FIELD], serial["worst"]["values"][FIELD]
    assert worst < first  # shrunk
    assert worst == _latency(worst_path) and worst == int(worst)  # hypothesis prefers whole numbers
    assert all(p["verdict"] == "pass" for p in serial["points"] if p["values"][FIELD] < worst)
    assert any(p["values"][FIELD] == worst - 1 for p in serial["points"])  # the threshold: the one below passed
    assert worst_path.read_text().startswith("# Found by hil search")
    run = _hil("run", str(worst_path), "--out", str(tmp_path / "runs"))
    assert run.returncode == 1, run.stdout + run.stderr  # the written scenario fails on its own
    assert serial["worst"]["why"].split()[1] in run.stdout  # the check the search saw fail

    assert (reports["jobs2"]["jobs"], reports["dask"]["cluster"]) == (2, cluster.address)
    for way in ("jobs2", "dask"):
        r = reports[way]
        assert [(p["values"], p["verdict"], p["why"]) for p in r["points"]] == \
            [(p["values"], p["verdict"], p["why"]) for p in serial["points"]], way
        assert r["worst"]["values"] == serial["worst"]["values"] and _latency(Path(r["worst_path"])) == worst
        assert r["first_failure"]["values"] == serial["first_failure"]["values"]
        # every run it made, ahead of the search or not, is a whole log in the point's folder (runs/, as a suite's)
        for p in r["points"] + r["speculative"]:
            assert Path(p["run_dir"]).parent == Path(p["scenario_path"]).parent / "runs"
            assert (Path(p["run_dir"]) / "run.mcap").is_file(), p
    audit = _hil("audit", str(Path(reports["jobs2"]["worst"]["run_dir"]) / "run.mcap"))
    assert audit.returncode == 0, audit.stdout + audit.stderr
    print(f"search from {first} to {worst} ms in {serial['runs']} points: " + ", ".join(
        f"{w} {walls[w]:.1f} s (+{len(reports[w]['speculative'])} ahead)" for w in walls))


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
