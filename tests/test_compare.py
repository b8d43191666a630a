"""hil compare: two real lockstep runs of one scenario side by side (one pushed off its path), checked against
an independent reading of the logs; the refusals (other scenario, other robot, damaged log, no states) as one
line and exit 2 from the command in a subprocess; and --replay through the sim plant's own model (exact) and
through a perturbed one (drifts)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest
import yaml

from harness.contract import vocabulary as vocab
from harness.contract import wire
from harness.contract.scenario import parse_scenario
from harness.evaluate.compare import compare_logs, replay_errors
from harness.log.reader import read_log
from harness.model.dynamics import gravity, pin_robot
from harness.model.robots import load_robot, mujoco_model
from harness.run.runner import run_scenario
from tests.conftest import write_wire_log

ROOT = Path(__file__).resolve().parent.parent
HIL = [sys.executable, "-m", "harness.cli.main"]
BASE = {**yaml.safe_load((ROOT / "scenarios/computed_torque.yaml").read_text()), "duration_s": 1.5}
PUSH = [{"kind": "joint_torque", "torque": 3.0, "onset_s": 0.5}]  # leaves the path by ~0.1 m: ee checks fail


def _write(folder: Path, name: str, **fields) -> Path:
    p = folder / f"{name}.yaml"
    p.write_text(yaml.safe_dump({**BASE, "name": name, **fields}, sort_keys=False))
    return p


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two 1.5 s computed-torque runs of one scenario, the second pushed by 3 Nm per joint from 0.5 s."""
    tmp = tmp_path_factory.mktemp("compare")
    out = {}
    for name, extra in (("plain", {}), ("pushed", {"disturbances": PUSH})):
        r = run_scenario(_write(tmp, name, **extra), out=tmp / "runs")
        assert r.outcome == vocab.FINISHED, r.problems
        out[name] = r.log_path
    return tmp, out


def _hil(*args, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([*HIL, "compare", *map(str, args)], capture_output=True, text=True, timeout=120, cwd=cwd)


def _ee(robot_name: str, q: np.ndarray) -> np.ndarray:
    """Forward kinematics by pinocchio on the robot's MJCF, here, not through harness.model.dynamics."""
    robot = load_robot(robot_name)
    model = pin.buildModelFromMJCF(str(robot.model_path))
    data = model.createData()
    frame = model.getFrameId(robot.ee_frame)
    out = []
    for x in q:
        pin.framesForwardKinematics(model, data, x)
        out.append(data.oMf[frame].translation.copy())
    return np.array(out)


def test_a_run_compared_with_itself_differs_nowhere_and_exits_0(runs):
    tmp, logs = runs
    c = compare_logs(read_log(logs["plain"]), read_log(logs["plain"]))
    assert len(c.seq) == 150 and c.only_a == c.only_b == 0
    for d in c.diffs.values():
        assert np.all(d.rms == 0) and np.all(d.max == 0), d.name
    assert np.all(c.ee_diff == 0) and c.agree
    cli = _hil(logs["plain"], logs["plain"], "--out", tmp / "same", cwd=tmp)
    assert cli.returncode == 0, cli.stdout + cli.stderr
    assert "SAME" in cli.stdout.splitlines()[-2] and (tmp / "same" / "compare.svg").is_file()


def test_a_pushed_run_differs_by_what_an_independent_reading_finds_and_exits_1_naming_the_checks(runs):
    tmp, logs = runs
    a, b = read_log(logs["plain"]), read_log(logs["pushed"])
    c = compare_logs(a, b)
    # independently: pair by seq, B - A
    ia = {int(s): i for i, s in enumerate(a.states.seq)}
    ib = {int(s): i for i, s in enumerate(b.states.seq)}
    seq = sorted(set(ia) & set(ib))
    assert c.seq.tolist() == seq
    xa, xb = [ia[s] for s in seq], [ib[s] for s in seq]
    for name, attr in (("q", "q"), ("dq", "dq"), ("tau", "effort")):
        d = getattr(b.states, attr)[xb] - getattr(a.states, attr)[xa]
        np.testing.assert_allclose(c.diffs[name].rms, np.sqrt((d**2).mean(axis=0)), rtol=1e-12)
        np.testing.assert_allclose(c.diffs[name].max, np.abs(d).max(axis=0), rtol=1e-12)
        np.testing.assert_allclose(c.diffs[name].at_s, np.array(seq)[np.abs(d).argmax(axis=0)] / 100.0)
    before = np.array(seq) < 50  # the push starts at 0.5 s: until then both runs are the same run
    assert np.all(c.q_diff[before] == 0) and np.abs(c.q_diff[~before]).max() > 0.1
    ee = np.linalg.norm(_ee("serial_3r", b.states.q[xb]) - _ee("serial_3r", a.states.q[xa]), axis=1)
    np.testing.assert_allclose(c.ee_diff, ee, atol=1e-12)
    assert ee.max() > 0.05
    off = {v.name: (v.a, v.b) for v in c.disagreements}
    assert off == {"ee_rmse": ("PASS", "FAIL"), "ee_max_err": ("PASS", "FAIL")}

    cli = _hil(logs["plain"], logs["pushed"], "--out", tmp / "pushed", cwd=tmp)
    assert cli.returncode == 1, cli.stdout + cli.stderr
    verdict = [line for line in cli.stdout.splitlines() if line.startswith("DIFFER")]
    assert len(verdict) == 1 and "ee_rmse (PASS vs FAIL)" in verdict[0], cli.stdout
    figure = (tmp / "pushed" / "compare.svg").read_text()
    for cls in ('class="reference"', 'class="a"', 'class="b"', 'class="ee-diff"', 'class="q-diff j2"'):
        assert cls in figure


def _state(k: int, nq: int) -> wire.JointState:
    names = tuple(f"joint{j + 1}" for j in range(nq))
    return wire.JointState(k * 10_000_000, names, np.zeros(nq), np.zeros(nq), np.zeros(nq))


def _scenario(**fields):
    return parse_scenario(yaml.safe_dump({**BASE, "name": "other", **fields}), robots=load_robot)


def test_logs_that_are_not_two_runs_of_one_scenario_on_one_robot_are_one_line_and_exit_2(runs):
    tmp, logs = runs
    cases = {
        "duration_s": write_wire_log(tmp / "longer.mcap", [("state", k, _state(k, 3)) for k in range(3)],
                                     scenario=_scenario(duration_s=2.0)),
        "different robots": write_wire_log(tmp / "4r.mcap", [("state", k, _state(k, 4)) for k in range(3)],
                                           scenario=_scenario(robot="serial_4r")),
        "no state channel": write_wire_log(tmp / "stateless.mcap", [("command", 0, wire.TorqueCommand(
            0, 0, np.zeros(3)))], scenario=_scenario()),
    }
    damaged = tmp / "damaged.mcap"
    data = logs["plain"].read_bytes()
    damaged.write_bytes(data[: len(data) // 2])
    cases["truncated MCAP file"] = damaged
    for why, other in cases.items():
        cli = _hil(logs["plain"], other, "--out", tmp / f"refused-{other.stem}", cwd=tmp)
        assert cli.returncode == 2, (why, cli.stdout, cli.stderr)
        lines = cli.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and why in lines[0], (why, cli.stderr)
        assert str(other) in lines[0] and not (tmp / f"refused-{other.stem}").exists()
        assert cli.stdout == ""
    replay = _hil("--replay", cases["no state channel"], cwd=tmp)
    assert replay.returncode == 2 and len(replay.stderr.strip().splitlines()) == 1, replay.stderr


def _heavier(tmp: Path, factor: float = 1.3) -> Path:
    """The 3R arm with every link's mass and inertia scaled: a model the plant was not."""
    spec = mujoco.MjSpec.from_file(str(load_robot("serial_3r").model_path))
    for body in spec.bodies:
        if body.name != "world":
            body.mass *= factor
            body.inertia = [x * factor for x in body.inertia]
    path = tmp / "heavy_3r.xml"
    path.write_text(spec.to_xml())
    return path


def test_replay_through_the_plants_own_model_is_exact_and_through_another_drifts(runs):
    tmp, logs = runs
    log = read_log(logs["plain"])
    own = replay_errors(log, load_robot("serial_3r"))
    # the lockstep plant held each command from its state's instant over the whole period and logged it as the
    # next state's effort, float64 for float64: the same MuJoCo model stepped from the logged state with those
    # torques retraces the plant's steps exactly, so the tolerance is round-off (0 measured)
    assert own.source == "state" and own.starts == 40 and own.counts[0] == 40
    assert np.nanmax(own.median) < 1e-9 and np.nanmax(own.p95) < 1e-9
    heavy = replay_errors(log, load_robot(str(_heavier(tmp))))
    # measured: 0.5, 4.4, 52 mrad median on the three joints at 0.1 s, 0.01..0.8 rad at 0.5 s
    assert heavy.median[0].max() > 0.01 and np.all(heavy.median[1] > heavy.median[0])
    cli = _hil("--replay", logs["plain"], "--robot", _heavier(tmp), "--out", tmp / "replay", cwd=tmp)
    assert cli.returncode == 0, cli.stdout + cli.stderr
    assert "heavy_3r" in cli.stdout and "the log's own robot (serial_3r)" in cli.stdout
    assert 'class="model1 j2"' in (tmp / "replay" / "replay.svg").read_text()
    other = _hil("--replay", logs["plain"], "--robot", "serial_4r", cwd=tmp)
    assert other.returncode == 2 and "different robots" in other.stderr and len(other.stderr.splitlines()) == 1


LAB = {"file": "serial_3r", "name": "serial_3r_lab",  # a drive and a load the plain arm's description lacks
       "dynamics": {"armature": [0.05, 0.04, 0.03], "damping": [0.8, 0.6, 0.4], "frictionloss": [0.3, 0.2, 0.1],
                    "payload": {"mass": 0.5, "com": [0.0, 0.0, 0.02]}, "delay_ms": 3.0}}


def test_an_arm_with_a_dynamics_block_replays_its_own_log_better_than_the_plain_arm(runs, tmp_path):
    """The "arm" is the sim plant stepping a robot file with a dynamics block; the replay through that file is
    the calibrated twin (exact, as above: the torque in force switches 3 ms into each period, where the plant's
    applied-command reports say), through the plain serial_3r the uncalibrated one."""
    r = run_scenario(_write(tmp_path, "lab", robot=LAB, checks={}), out=tmp_path / "runs")
    assert r.outcome == vocab.FINISHED, r.problems
    log = read_log(r.log_path)
    lab_file = tmp_path / "serial_3r_lab.yaml"
    lab_file.write_text(yaml.safe_dump(LAB))
    twin = replay_errors(log, load_robot(str(lab_file)))
    plain = replay_errors(log, load_robot("serial_3r"))
    assert np.nanmax(twin.median) < 1e-9
    # measured: plain 12, 32, 436 mrad median at 0.1 s; 0.3..4.8 rad at 0.5 s
    assert np.all(plain.median[0] > 1e-3) and np.all(plain.median[1] > 0.1)


def test_a_bridge_log_replays_its_1khz_state_raw_with_the_arms_gravity_added(tmp_path):
    """A log as the FR3 bridge writes it: state_raw every 1 ms with tau_J_d (the torque less the gravity the
    arm adds itself, at the pose its command was written from), states at 100 Hz. Made here by stepping the
    arm in MuJoCo; replayed through the same model it is retraced, so the gravity went back in."""
    robot = load_robot("serial_3r")
    m = mujoco_model(robot)
    d = mujoco.MjData(m)
    d.qpos[:] = robot.q_home
    mujoco.mj_forward(m, d)
    pr = pin_robot(robot)
    items, names = [], robot.joint_names
    for i in range(1500):
        q, dq = d.qpos.copy(), d.qvel.copy()
        excitation = 0.5 * np.sin(2 * np.pi * np.array([0.7, 1.1, 1.9]) * i / 1000)
        if i:
            # stamped by the wall clock of an arm slower than real time (1.1 ms a cycle, jittered); the robot's
            # own clock, in the frame_id as the bridge writes it, is the one the physics stepped on
            wall = i * 1_100_000 + (i * 7919 % 200_000)
            items.append(("state_raw", i, wire.JointState(wall, names, q, dq, applied,
                                                          frame_id=wire.robot_time_frame(i * 1_000_000))))
            if i % 10 == 0:
                items.append(("state", i // 10, wire.JointState(i * 1_000_000, names, q, dq, applied + gravity(pr, q))))
        applied = excitation  # tau_J_d of the next row
        d.ctrl[:] = excitation + gravity(pr, q)
        mujoco.mj_step(m, d)
    log = read_log(write_wire_log(tmp_path / "bridge.mcap", items, scenario=_scenario(clock="realtime")))
    assert log.states_raw.robot_time_ns[:2].tolist() == [1_000_000, 2_000_000]
    r = replay_errors(log, robot)
    assert r.source == "state_raw" and r.dt_s == pytest.approx(1e-3) and r.counts[0] == 40
    assert np.nanmax(r.median) < 1e-9, r.median
