"""Bad paths and files from the command line: one line naming the file and the reason, exit 2, no traceback,
no hang; what a careless user or a hostile file gave the harness before (tracebacks, a FIFO that never
returned, /dev/zero read to the end of memory)."""

from __future__ import annotations

import datetime as dt
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from harness.contract.errors import SuiteError
from harness.model.robots.from_file import read_description
from harness.model.robots.tree import default_ee
from harness.run import suite as suites

ROOT = Path(__file__).resolve().parent.parent
BASE = yaml.safe_load((ROOT / "scenarios/computed_torque.yaml").read_text())


def _hil(*args: str, timeout: float = 60, prefix: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    return subprocess.run([*prefix, sys.executable, "-m", "harness.cli.main", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def _refused(r: subprocess.CompletedProcess, *fragments: str) -> None:
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    for f in fragments:
        assert f in r.stderr, r.stderr


def _scenario(tmp: Path, name: str = "bad", **fields) -> Path:
    p = tmp / f"{name[:50]}.yaml"
    p.write_text(yaml.safe_dump({**BASE, "name": name, "duration_s": 1.0, **fields}, sort_keys=False))
    return p


def _read_only(tmp: Path) -> tuple[Path, tuple[str, ...]]:
    """A folder this test's hil cannot write in, and the command prefix that makes it so: root writes
    anywhere, so as root hil runs in a user namespace of its own (where the folder's owner is unmapped)."""
    d = tmp / "read-only"
    d.mkdir()
    d.chmod(0o555)
    if os.geteuid() != 0:
        return d, ()
    if shutil.which("unshare") is None or subprocess.run(["unshare", "-U", "true"]).returncode != 0:
        pytest.skip("running as root without user namespaces: no folder is read-only")
    return d, ("unshare", "-U")


@pytest.mark.parametrize("make, fragment", [
    (lambda t: _scenario(t, criteria=[{"metric": "ee_error", "success": "<= 5 mm", "window": {"delay_s": 100}}]),
     "criteria.0.window: what it judges starts at 100 s"),
    (lambda t: _scenario(t, criteria=[{"metric": "ee_error", "success": "<= 5 mm",
                                       "window": {"eventually_within_s": 100}}]),
     "criteria.0.window: what it judges starts at 100 s"),
    (lambda t: _scenario(t, criteria=[{"metric": "ee_error", "success": "<= 1e400 mm"}]), "beyond a float's range"),
    (lambda t: _scenario(t, lockstep_timeout_s=1e10), "field lockstep_timeout_s: Input should be less than or equal"),
    (lambda t: _scenario(t, "a" * 300), "field name: String should have at most 200 characters"),
    (lambda t: (t / "deep.yaml", (t / "deep.yaml").write_text("a: " + "[" * 20000 + "]" * 20000))[0],
     "not valid YAML: nested too deeply"),
    (lambda t: Path("/dev/zero"), "/dev/zero: the scenario is a device, not a regular file"),
    (lambda t: Path("/dev/urandom"), "/dev/urandom: the scenario is a device"),
    (lambda t: (t / "fifo.yaml", os.mkfifo(t / "fifo.yaml"))[0], "the scenario is a FIFO, not a regular file"),
    (lambda t: (t / "huge.yaml", (t / "huge.yaml").write_text("# " + "x" * (5 << 20)))[0], "larger than 4 MiB"),
    (lambda t: t, "the scenario is a folder"),
], ids=["delay-after-end", "eventually-after-end", "bound-1e400", "timeout-1e10", "name-300", "nested-yaml",
        "dev-zero", "dev-urandom", "fifo", "5-MiB", "folder"])
def test_a_scenario_that_cannot_be_run_is_one_line_and_exit_2(tmp_path, make, fragment):
    path = make(tmp_path)
    t0 = time.monotonic()
    r = _hil("run", str(path), "--out", str(tmp_path / "runs"), timeout=30)  # a FIFO used to hang here for good
    _refused(r, fragment)
    assert time.monotonic() - t0 < 30 and not (tmp_path / "runs").exists()  # refused before any run folder


def test_out_that_is_a_file_or_read_only_is_one_line_for_run_and_suite(tmp_path):
    sc = _scenario(tmp_path, "ok")
    afile = tmp_path / "afile"
    afile.write_text("x")
    suite = tmp_path / "suite.yaml"
    suite.write_text(yaml.safe_dump({"name": "s", "scenarios": [str(sc)]}))
    _refused(_hil("run", str(sc), "--out", str(afile)), f"--out {afile}: a file, not a folder")
    _refused(_hil("run", str(sc), "--out", str(afile / "sub")), "Not a directory")
    _refused(_hil("suite", str(suite), "--out", str(afile)), f"--out {afile}: a file, not a folder")
    ro, prefix = _read_only(tmp_path)
    _refused(_hil("run", str(sc), "--out", str(ro), prefix=prefix), f"--out {ro}", "Permission denied")
    _refused(_hil("suite", str(suite), "--out", str(ro / "suite"), prefix=prefix), f"--out {ro / 'suite'}",
             "Permission denied")


def test_a_dangling_symlink_at_the_run_folders_name_gets_the_next_number(tmp_path):
    sc = _scenario(tmp_path, "ok", duration_s=0.3)
    out = tmp_path / "runs"
    out.mkdir()
    now = dt.datetime.now()
    for k in range(90):  # every name the run could take in the next 90 s
        (out / f"ok-{(now + dt.timedelta(seconds=k)).strftime('%Y%m%d-%H%M%S')}").symlink_to(tmp_path / "gone")
    r = _hil("run", str(sc), "--out", str(out), timeout=90)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    made = [p for p in out.iterdir() if p.is_dir() and not p.is_symlink()]
    assert len(made) == 1 and made[0].name.endswith("-2") and (made[0] / "run.mcap").is_file()


def test_a_bad_cluster_address_and_a_crafted_resume_summary_are_one_line(tmp_path):
    sc = _scenario(tmp_path, "ok")
    suite = tmp_path / "suite.yaml"
    suite.write_text(yaml.safe_dump({"name": "s", "scenarios": [str(sc)]}))
    for addr in ("tcp://127.0.0.1:99999", "tcp://127.0.0.1:port"):
        _refused(_hil("suite", str(suite), "--cluster", addr), f"scheduler address {addr!r}: the port is not a number")
    _refused(_hil("worker", "--scheduler", "tcp://127.0.0.1:99999"), "the port is not a number")
    out = tmp_path / "out"
    out.mkdir()
    row = {"id": "ok", "verdict": "pass", "wall_s": 1.0, "scenario_path": str(sc)}
    for crafted, why in [([1], "not a mapping"), ([{**row, "checks": [{"name": "x"}]}], "field(s) of the wrong type"),
                         ([{**row, "checks": "no"}], "checks"), ([{**row, "wall_s": "slow"}], "wall_s"),
                         ([{**row, "regressions": [{"metric": "x"}]}], "text")]:
        (out / "summary.json").write_text(json.dumps({"suite": "s", "scenarios": crafted}))
        _refused(_hil("suite", str(suite), "--resume", str(out)), "its summary.json is not a suite summary", why)
    (out / "summary.json").write_text("[" * 100000)
    _refused(_hil("suite", str(suite), "--resume", str(out)), "summary.json: the suite summary is not JSON")


def _sweep(n: int, base: str = "ok.yaml") -> dict:
    return {"sweep": {"base": base, "vary": {"seed": {"start": 0, "stop": n - 1, "step": 1}}}}


def test_sweeps_are_counted_before_they_are_drawn_one_cap_per_suite(tmp_path):
    _scenario(tmp_path, "ok")
    huge = tmp_path / "huge.yaml"
    huge.write_text(yaml.safe_dump({"name": "huge", "scenarios": [_sweep(1000) for _ in range(300)]}))
    t0 = time.monotonic()
    r = _hil("suite", str(huge), "--out", str(tmp_path / "o1"))
    _refused(r, f"300000 scenarios, more than the {suites.MAX_JOBS} a suite may have", "scenarios.0 with 1000")
    assert time.monotonic() - t0 < 30 and not (tmp_path / "o1").exists()  # nothing written, nothing drawn
    drawn = tmp_path / "drawn.yaml"
    drawn.write_text(yaml.safe_dump({"name": "drawn", "scenarios": [{"sweep": {"base": "ok.yaml", "vary": {
        "seed": {"random": {"low": 0, "high": 10**9}, "samples": 10**9}}}}]}))
    t0 = time.monotonic()
    with pytest.raises(SuiteError, match="samples: Input should be less than or equal to 1000"):
        suites.load_suite(drawn, tmp_path / "o2")  # 8 GB of draws before
    assert time.monotonic() - t0 < 5 and not (tmp_path / "o2").exists()


def test_a_signal_stops_a_suites_expansion(tmp_path):
    _scenario(tmp_path, "ok")
    big = tmp_path / "big.yaml"
    big.write_text(yaml.safe_dump({"name": "big", "scenarios": [_sweep(1000), _sweep(1000)]}))  # at the cap
    p = subprocess.Popen([sys.executable, "-m", "harness.cli.main", "suite", str(big), "--out", str(tmp_path / "o")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    deadline = time.monotonic() + 60
    while not list((tmp_path / "o").glob("scenarios/*.yaml")) and time.monotonic() < deadline:
        time.sleep(0.1)  # expanding
    p.send_signal(signal.SIGTERM)
    t0 = time.monotonic()
    _out, err = p.communicate(timeout=30)
    assert p.returncode == 128 + signal.SIGTERM and time.monotonic() - t0 < 10, err
    assert "stopped by a signal while its scenarios were being expanded" in err and "Traceback" not in err
    assert len(list((tmp_path / "o/scenarios").iterdir())) < 2000


def test_search_ends_with_exit_2_on_a_point_that_cannot_be_made(tmp_path):
    sc = _scenario(tmp_path, "ct")
    r = _hil("search", str(sc), "--vary", "controller.kind=no_such_kind,computed_torque", "--budget", "4",
             "--out", str(tmp_path / "s"), timeout=120)
    _refused(r, "cannot be made", "no_such_kind")
    assert "none found" not in r.stdout and "no failing scenario" not in r.stdout
    report = json.loads((tmp_path / "s/search.json").read_text())
    assert report["stopped"] and report["worst"] is None
    bad = _scenario(tmp_path, "bad", controller={"kind": "no_such_kind"})
    _refused(_hil("search", str(bad), "--vary", "seed=0:3", "--budget", "2", "--out", str(tmp_path / "s2")),
             "field controller")
    assert not (tmp_path / "s2").exists()  # the base is checked before anything is made


# ---------------------------------------------------------------- robot files


def _urdf(path: Path, hinges: int, fixed: int, chain: bool) -> Path:
    """An arm of ``hinges`` revolute joints, then ``fixed`` massless frames: each on the last (a chain) or all
    on the arm's tip (a star)."""
    inertia = '<inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/>'
    out = ['<robot name="big">', f'<link name="base"><inertial><mass value="1"/>{inertia}</inertial></link>']
    prev = "base"
    for i in range(hinges):
        out.append(f'<link name="l{i}"><inertial><origin xyz="0 0 0.05"/><mass value="0.5"/>{inertia}</inertial></link>'
                   f'<joint name="j{i}" type="revolute"><parent link="{prev}"/><child link="l{i}"/>'
                   f'<origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 1 0"/>'
                   f'<limit lower="-2" upper="2" velocity="2" effort="50"/></joint>')
        prev = f"l{i}"
    tip = prev
    for k in range(fixed):
        out.append(f'<link name="f{k}"/><joint name="fj{k}" type="fixed"><parent link="{prev}"/><child link="f{k}"/>'
                   f'<origin xyz="0 0 0.01" rpy="0.1 0 0"/></joint>')
        prev = f"f{k}" if chain else tip
    path.write_text("\n".join([*out, "</robot>"]))
    return path


def _parse_s(path: Path) -> float:
    t0 = time.perf_counter()
    tree, _fmt = read_description(path)
    default_ee(tree)
    return time.perf_counter() - t0


def test_urdf_parsing_is_linear_in_the_files_size(tmp_path):
    # a chain of frames was quadratic (the end effector's search walked to the root from every link: 20k
    # links 118 s); measured as the ratio of two sizes, not an absolute time, to stand a loaded machine
    small = _parse_s(_urdf(tmp_path / "small.urdf", 6, 10_000, chain=True))
    large = _parse_s(_urdf(tmp_path / "large.urdf", 6, 40_000, chain=True))
    assert large < 8 * small + 0.5, (small, large)  # 4x the links: linear is ~4x, quadratic ~16x
    star = _urdf(tmp_path / "star.urdf", 6, 150_000, chain=False)
    assert star.stat().st_size > 20e6
    assert _parse_s(star) < 15  # 20 MB within seconds (6 s on two loaded cores)


def test_robot_files_out_of_bounds_are_one_line(tmp_path):
    rope = _urdf(tmp_path / "rope.urdf", 3000, 0, chain=True)  # a RecursionError in ET.indent before
    _refused(_hil("info", "--robot", str(rope)), "3000 driven joints", "at most 64")
    fifo = tmp_path / "fifo.urdf"
    os.mkfifo(fifo)
    _refused(_hil("info", "--robot", str(fifo), timeout=30), "the robot file is a FIFO")
    big = tmp_path / "big.urdf"
    with open(big, "wb") as f:
        f.truncate(65 << 20)  # over the cap; only the cap is read
    _refused(_hil("info", "--robot", str(big)), "larger than 64 MiB")
    mapping = tmp_path / "arm.yaml"
    mapping.write_text("file: " + "[" * 20000)
    _refused(_hil("info", "--robot", str(mapping)), "nested too deeply")
