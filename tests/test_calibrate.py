"""hil calibrate: the sim plant's dynamics fitted to an arm's logs (harness.evaluate.calibrate, mujoco.sysid).

The round trip: a perturbed 3R robot file (armature, damping, friction, a payload, a command delay) is the
"arm"; lockstep excitation runs of scenarios/calibrate_3r.yaml on it, then ``hil calibrate --robot serial_3r``
must give back each value it was built with."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest
import yaml
from mcap.writer import Writer

from conftest import ROOT
from harness.cli.main import run_command
from harness.contract import wire
from harness.contract.scenario import Scenario
from harness.evaluate.calibrate import Record, fit
from harness.log.recorder import MESSAGE_ENCODING, SCHEMA_ENCODING
from harness.model.robots import load_robot
from harness.run.runner import run_scenario

TRUTH = {"armature": [0.05, 0.05, 0.05], "damping": [0.8, 0.8, 0.8], "frictionloss": [0.3, 0.3, 0.3],
         "payload": {"mass": 0.5, "com": [0.03, 0.0, 0.0]}, "delay_ms": 2.0}
ARM = {"file": "serial_3r", "name": "arm_3r", "dynamics": TRUTH}
NOISE = {"kind": "sensor_noise", "q_std": 2e-4, "dq_std": 5e-3}


@pytest.fixture(scope="module")
def arm_logs(tmp_path_factory):
    """Three 4 s lockstep runs of the calibration scenario on the perturbed arm, seeds 0..2, with encoder-like
    noise on the measured q and dq (the torques in the log are exact, as a drive's are not either)."""
    tmp = tmp_path_factory.mktemp("arm")
    base = yaml.safe_load((ROOT / "scenarios" / "calibrate_3r.yaml").read_text())
    logs = []
    for seed in range(3):
        p = tmp / f"cal_{seed}.yaml"
        sc = {**base, "name": f"cal_{seed}", "seed": seed, "robot": ARM, "disturbances": [NOISE]}
        p.write_text(yaml.safe_dump(sc))
        r = run_scenario(p, out=tmp / "runs")
        assert r.outcome == "finished" and r.passed, r.problems
        logs.append(r.log_path)
    return tmp / "runs", logs


def _close(value, truth, interval) -> bool:
    """Within 10 % of the truth (1 mm / 0.1 ms / 0.01 of a zero), or inside the 95 % interval."""
    inside = interval is not None and interval[0] - 1e-9 <= truth <= interval[1] + 1e-9
    return inside or abs(value - truth) <= max(0.1 * abs(truth), 1e-3)


def test_3r_round_trip_recovers_every_parameter(arm_logs, tmp_path, capsys):
    folder, _ = arm_logs
    out = tmp_path / "arm_3r_lab.yaml"
    assert run_command(["calibrate", str(folder), "--robot", "serial_3r", "--out", str(out)]) == 0
    printed = capsys.readouterr()
    assert "iteration 1" in printed.err and "rollout error" in printed.err  # progress on the terminal
    data = yaml.safe_load(out.read_text())
    assert data["file"] == "serial_3r" and data["name"] == "arm_3r_lab"
    dyn, iv = data["dynamics"], data["dynamics"]["intervals"]
    rows = []
    for kind in ("armature", "damping", "frictionloss"):
        for j, (v, t, i) in enumerate(zip(dyn[kind], TRUTH[kind], iv[kind])):
            rows.append((f"{kind} joint{j + 1}", v, t, i))
    rows.append(("payload mass", dyn["payload"]["mass"], TRUTH["payload"]["mass"], iv["payload_mass"]))
    for a, v, t, i in zip("xyz", dyn["payload"]["com"], TRUTH["payload"]["com"], iv["payload_com"]):
        rows.append((f"payload com {a}", v, t, i))
    rows.append(("delay_ms", dyn["delay_ms"], TRUTH["delay_ms"], iv["delay_ms"]))
    with capsys.disabled():
        print("\n  parameter            truth     fitted    95 % interval")
        for name, v, t, i in rows:
            print(f"  {name:18} {t:8.4g} {v:10.5g}    {i}")
    bad = [r for r in rows if not _close(r[1], r[2], r[3])]
    assert not bad, bad
    assert len(dyn["fitted_from"]) == 2  # every other log validates
    report = out.with_name("arm_3r_lab.report.html")
    assert report.exists() and "Parameters" in report.read_text()
    twin = load_robot(str(out))  # the calibrated twin, as hil run loads it
    assert twin.command_delay_s == pytest.approx(0.002, abs=1e-4)


def test_recalibrating_part_of_a_lab_file_keeps_the_rest(arm_logs, tmp_path):
    """--robot a lab file, --params payload: the payload is fitted from the lab file's drives, and the drives
    stay in the output as that file had them; --validate names the validation log, the others all fit."""
    _, logs = arm_logs
    lab = tmp_path / "lab.yaml"
    drives = {k: v for k, v in TRUTH.items() if k != "payload"}
    lab.write_text(yaml.safe_dump({"file": "serial_3r", "dynamics": {**drives, "fitted_from": ["earlier.mcap"]}}))
    out = tmp_path / "lab2.yaml"
    assert run_command(["calibrate", str(logs[0]), str(logs[1]), "--validate", str(logs[2]), "--robot", str(lab),
                        "--out", str(out), "--params", "payload"]) == 0
    dyn = yaml.safe_load(out.read_text())["dynamics"]
    assert {k: dyn[k] for k in drives} == drives
    assert dyn["payload"]["mass"] == pytest.approx(0.5, rel=0.1)
    assert dyn["fitted_from"] == [str(logs[0]), str(logs[1]), "earlier.mcap"]
    assert set(dyn["intervals"]) == {"payload_mass", "payload_com"}


def test_a_static_arm_excites_nothing_and_nothing_of_it_is_written():
    """An arm held still under its own gravity torque: rotor inertia, damping, friction and the delay have no
    effect on the motion, so they are reported unidentified and left out (the payload's mass is seen: 0)."""
    robot = load_robot("serial_3r")
    m = mujoco.MjModel.from_xml_path(str(robot.model_path))
    d = mujoco.MjData(m)
    d.qpos[:] = robot.q_home
    mujoco.mj_forward(m, d)
    n = 150
    rec = Record("still", ROOT / "still.mcap", np.arange(n), np.tile(robot.q_home, (n, 1)), np.zeros((n, 3)),
                 np.tile(d.qfrc_bias, (n, 1)), 0.01, 0.001, "state")
    cal = fit([rec.part(0, 0.75, "fit")], [rec.part(0.75, 1, "val")], robot,
              ("armature", "damping", "frictionloss", "payload", "delay"), report=False)
    dyn, notes = cal.dynamics()
    assert dyn.armature is None and dyn.damping is None and dyn.frictionloss is None and dyn.delay_ms == 0.0
    assert "delay_ms" not in dyn.intervals and "armature" not in dyn.intervals
    assert not cal.estimates["armature_joint1"].identified and not cal.estimates["delay_ms"].identified
    assert any("armature of joint1 not identified" in s for s in notes)
    assert any("delay not identified" in s for s in notes)
    assert dyn.payload is not None and dyn.payload.mass == pytest.approx(0.0, abs=1e-3)


def _empty_mcap(path):
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/hil/run_x/other", "json", sid)
        w.add_message(cid, log_time=1, data=b"{}", publish_time=1)
        w.finish()


def test_bad_input_is_one_line_and_exit_2(arm_logs, tmp_path, capsys):
    _, logs = arm_logs
    empty = tmp_path / "empty"
    empty.mkdir()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(logs[0].read_bytes()[:-4000])
    bare = tmp_path / "bare.mcap"
    _empty_mcap(bare)
    heavier = tmp_path / "heavier_3r.xml"  # the 3R's joints, names and all, on heavier links
    heavier.write_text(load_robot("serial_3r").model_path.read_text().replace('mass="0.6"', 'mass="0.7"'))
    out = tmp_path / "lab.yaml"
    cases = {
        "whose links (masses, inertias, joint places) are not those of heavier_3r": [str(logs[0]), "--robot",
                                                                                    str(heavier)],
        "no run logs": [str(empty), "--robot", "serial_3r"],
        "truncated": [str(cut), "--robot", "serial_3r"],
        "no state or state_raw messages": [str(bare), "--robot", "serial_3r"],
        "not serial_4r's": [str(logs[0]), "--robot", "serial_4r"],
        "--params: stiffness": [str(logs[0]), "--robot", "serial_3r", "--params", "armature,stiffness"],
        "a robot mapping file ends in .yaml": [str(logs[0]), "--robot", "serial_3r", "--out", str(tmp_path / "x.txt")],
        "--window -1": [str(logs[0]), "--robot", "serial_3r", "--window", "-1"],
    }
    for why, args in cases.items():
        if "--out" not in args:
            args = [*args, "--out", str(out)]
        assert run_command(["calibrate", *args]) == 2, why
        err = [line for line in capsys.readouterr().err.splitlines() if not line.startswith("calibrate: ")]
        assert len(err) == 1 and err[0].startswith("error: ") and why in err[0], (why, err)
        assert "Traceback" not in err[0]
        assert not out.exists() and not list(tmp_path.glob("*.report.html")), why


def _raw_log(path, arm, seconds: float, configured: bool = False) -> None:
    """An FR3-bridge-like log: ``state_raw`` every 1 ms with tau_J_d, the torque without gravity, of an arm that
    holds up its links' weight (MuJoCo's gravcomp) and a payload's only when its run configured it (the run's
    robot file has it, which the bridge tells the FCI), under a PD pull around its home pose plus sines; the
    scenario in the metadata, as hil run writes it."""
    from harness.model.robots import PAYLOAD_BODY

    robot = load_robot(arm)
    spec = mujoco.MjSpec.from_file(str(robot.model_path))
    for body in spec.bodies:
        body.gravcomp = 1.0 if configured or body.name != PAYLOAD_BODY else 0.0
    m = spec.compile()
    m.opt.timestep = 1e-3
    d = mujoco.MjData(m)
    d.qpos[:] = robot.q_home
    mujoco.mj_forward(m, d)
    sc = yaml.safe_load((ROOT / "scenarios" / "calibrate_3r.yaml").read_text())
    sc.update(plant="fr3", clock="realtime", robot=arm if configured else "serial_3r")
    effective = Scenario.model_validate(sc, context={"resolve_controller": False}).model_dump(mode="json")
    amp, freq = np.array([4.0, 3.0, 1.5]), np.array([[0.7, 1.9], [1.1, 2.3], [1.3, 2.9]])
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2")
        sid = w.register_schema(wire.JointState.SCHEMA, SCHEMA_ENCODING, wire.SCHEMAS[wire.JointState.SCHEMA].encode())
        cid = w.register_channel("/hil/run_raw/state_raw", MESSAGE_ENCODING, sid)
        w.add_metadata("scenario", {"effective": json.dumps(effective)})
        tau = np.zeros(3)
        for i in range(int(seconds * 1000)):
            t_ns = i * 1_000_000
            # the wall clock of an arm slower than real time (1.1 ms a cycle, jittered) stamps it; the robot's own
            # clock, in the frame_id as the bridge writes it, is the one its physics stepped on
            wall = i * 1_100_000 + (i * 7919 % 300_000)
            msg = wire.JointState(wall, robot.joint_names, d.qpos.copy(), d.qvel.copy(), tau.copy(),
                                  frame_id=wire.robot_time_frame(t_ns))
            w.add_message(cid, log_time=wall + 1, publish_time=wall, sequence=i, data=msg.encode())
            t = i * 1e-3
            tau = (-20.0 * (d.qpos - robot.q_home) - 2.0 * d.qvel
                   + amp * (np.sin(2 * np.pi * freq[:, 0] * t) + np.sin(2 * np.pi * freq[:, 1] * t + 1.0)))
            d.ctrl[:] = tau
            mujoco.mj_step(m, d)
        w.finish()


@pytest.mark.parametrize("configured", [False, True], ids=["payload unconfigured", "payload configured"])
def test_bridge_state_raw_tau_j_d_on_a_gravity_compensated_arm(tmp_path, configured):
    """The FR3 bridge's input: 1 kHz state_raw, torques without gravity, the arm holding up its links' weight.
    A payload nobody told the arm of weighs, and is found in its weight and inertia; one its run's robot file
    configured is held up by the arm, and is found from its inertia and the torques that held it."""
    truth = {"armature": [0.05, 0.04, 0.03], "damping": [0.8, 0.6, 0.4], "frictionloss": [0.3, 0.2, 0.1],
             "payload": {"mass": 0.5, "com": [0.0, 0.0, 0.0]}}
    log = tmp_path / "raw.mcap"
    _raw_log(log, {"file": "serial_3r", "dynamics": truth}, 3.0, configured)
    out = tmp_path / "raw_lab.yaml"
    assert run_command(["calibrate", str(log), "--robot", "serial_3r", "--out", str(out),
                        "--params", "armature,damping,frictionloss,payload"]) == 0
    dyn = yaml.safe_load(out.read_text())["dynamics"]
    for kind in ("armature", "damping", "frictionloss"):
        assert np.allclose(dyn[kind], truth[kind], rtol=0.1), (kind, dyn[kind])
    assert dyn["payload"]["mass"] == pytest.approx(0.5, rel=0.1)
