"""Arms from files: URDFs of a public package (example-robot-data), MJCF, robot mappings, broken descriptions.

The references are independent of the importer: pinocchio's own URDF parser for kinematics and the
URDF's text (ElementTree) for limits.
"""

from __future__ import annotations

import importlib.metadata
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yaml

from harness.contract.errors import RobotError, ScenarioError
from harness.contract.scenario import load_scenario
from harness.model.dynamics import ee_position, mass_matrix, pin_robot
from harness.model.robots import load_robot, mujoco_model
from harness.present.summary import format_summary
from harness.run.runner import run_scenario

ROOT = Path(__file__).resolve().parent.parent
ERD = Path(str(importlib.metadata.distribution("example-robot-data").locate_file(
    "cmeel.prefix/share/example-robot-data/robots")))
PANDA = ERD / "panda_description/urdf/panda.urdf"
KINOVA = ERD / "kinova_description/robots/kinova.urdf"
SO101 = ERD / "so_arm_description/urdf/so101.urdf"
Z1 = ERD / "z1_description/urdf/z1.urdf"


def urdf_limits(path: Path, joint: str) -> dict[str, float]:
    el = next(j for j in ET.parse(path).getroot().findall("joint") if j.get("name") == joint)
    return {k: float(v) for k, v in el.find("limit").attrib.items()}


@pytest.mark.parametrize("path, ee, n, locked", [
    (PANDA, "panda_hand_tcp", 7, ["panda_finger_joint1", "panda_finger_joint2"]),
    (KINOVA, "j2s6s200_end_effector", 6, []),
    # a gripper's hinge at the end of the longest chain is the tool's, not the arm's: locked, the arm ends before it
    (SO101, "gripper_frame_link", 5, ["gripper"]),
    (Z1, "gripperStator", 6, ["jointGripper"]),
])
def test_a_public_urdf_loads_with_its_gripper_locked_and_its_limits(path, ee, n, locked):
    assert "package://" in path.read_text()  # meshes the harness never opens
    r = load_robot(str(path))
    assert r.nq == n and r.ee_frame == ee and r.source == str(path)
    assert not any(j in r.joint_names for j in locked)
    for j, name in enumerate(r.joint_names):
        lim = urdf_limits(path, name)
        assert r.dq_max[j] == lim["velocity"] and r.tau_max[j] == lim["effort"]
        assert (r.q_min[j], r.q_max[j]) == (lim["lower"], lim["upper"])
    assert np.all(r.q_home > r.q_min) and np.all(r.q_home < r.q_max)
    if locked:
        assert f"locked: {', '.join(locked)}" in r.notes


@pytest.mark.parametrize("path, frame", [(PANDA, "panda_hand_tcp"), (KINOVA, "j2s6s200_end_effector")])
def test_the_written_arm_moves_like_pinocchios_reading_of_the_urdf(path, frame):
    r = load_robot(str(path))
    full = pin.buildModelFromUrdf(str(path))
    locked = [i for i in range(1, full.njoints) if full.names[i] not in r.joint_names]
    ref = pin.buildReducedModel(full, locked, pin.neutral(full)) if locked else full
    data = ref.createData()
    pr = pin_robot(r)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.uniform(np.maximum(r.q_min, -3), np.minimum(r.q_max, 3))
        qr = np.concatenate([[np.cos(v), np.sin(v)] if ref.joints[i + 1].nq == 2 else [v] for i, v in enumerate(q)])
        pin.framesForwardKinematics(ref, data, qr)
        np.testing.assert_allclose(ee_position(pr, q), data.oMf[ref.getFrameId(frame)].translation, atol=1e-9)
        m = pin.crba(ref, data, qr)
        np.testing.assert_allclose(mass_matrix(pr, q), np.triu(m) + np.triu(m, 1).T, atol=1e-8)
    assert mujoco_model(r).nu == r.nq  # the plant's model: one motor per driven joint


def test_a_mapping_picks_joints_home_and_limits(tmp_path):
    home = [0.1, 0.2, 0.0, -1.8, 0.0, 2.0]
    mapping = {"file": str(PANDA), "name": "panda6", "ee_frame": "panda_link7",
               "joints": [f"panda_joint{i}" for i in range(1, 7)], "q_home": home, "tau_rate_max": 500,
               "limits": {"panda_joint5": {"tau_max": 10}}}
    spec = tmp_path / "panda6.yaml"
    spec.write_text(yaml.safe_dump(mapping))
    r = load_robot(str(spec))
    assert (r.name, r.nq, r.ee_frame, r.tau_rate_max) == ("panda6", 6, "panda_link7", 500)
    assert r.tau_max[4] == 10 and r.tau_max[0] == 87
    np.testing.assert_array_equal(r.q_home, home)
    assert "locked: panda_joint7, panda_finger_joint1, panda_finger_joint2" in r.notes


def test_a_scenario_names_a_urdf_relative_to_itself_and_runs_on_it(tmp_path):
    (tmp_path / "arms").mkdir()
    (tmp_path / "arms" / "panda.urdf").write_text(PANDA.read_text())
    data = yaml.safe_load((ROOT / "scenarios/computed_torque.yaml").read_text())
    data.update(name="panda_ct", robot="arms/panda.urdf", duration_s=2.0,
                path={"kind": "hypotrochoid", "c": 0.03, "period_s": 4, "plane": "xy"})
    sc = tmp_path / "s" / "panda.yaml"
    sc.parent.mkdir()
    sc.write_text(yaml.safe_dump(data))
    with pytest.raises(ScenarioError, match="no robot file"):
        load_scenario(sc, robots=load_robot)  # relative to the scenario's folder, not the working one
    data["robot"] = "../arms/panda.urdf"
    sc.write_text(yaml.safe_dump(data))
    res = run_scenario(sc, out=tmp_path / "runs")
    assert res.passed, (res.problems, [c for c in res.checks if not c.passed])
    assert res.metrics["ee_rmse_m"] < 0.005, res.metrics["ee_rmse_m"]
    assert res.scenario.robot == str((tmp_path / "arms" / "panda.urdf").resolve())
    assert format_summary(res).startswith("PASS  panda_ct  (panda, sim plant")


def write_urdf(tmp_path: Path, *, inertial2: bool = True, effort: bool = True) -> Path:
    """A two-link arm with a finger, written here: each flag breaks one thing."""
    inertia = '<inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>'
    effort_attr = 'effort="10"' if effort else ""
    limit = f'<limit lower="-2" upper="2" velocity="2" {effort_attr}/>'
    text = f"""<robot name="two">
  <link name="base"/>
  <link name="l1">{inertia}</link>
  <link name="l2">{inertia if inertial2 else ""}</link>
  <link name="finger">{inertia}</link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>{limit}</joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0.3 0 0" rpy="1.5707963 0 0"/><axis xyz="0 0 1"/>{limit}</joint>
  <joint name="f" type="prismatic"><parent link="l2"/><child link="finger"/><origin xyz="0.3 0 0"/><axis xyz="1 0 0"/><limit lower="0" upper="0.04" velocity="1" effort="5"/></joint>
</robot>
"""
    p = tmp_path / "two.urdf"
    p.write_text(text)
    return p


def test_broken_descriptions_get_one_line_errors_that_name_the_element(tmp_path):
    assert load_robot(str(write_urdf(tmp_path))).joint_names == ("j1", "j2")
    cases = [
        (dict(inertial2=False), {}, r"link 'l2' \(moved by joint \"j2\"\) has no <inertial>"),
        (dict(effort=False), {}, r'joint "j1" has no torque limit \(<limit effort>\).*limits: \{j1: \{tau_max: \.\.\.\}\}'),
        ({}, {"ee_frame": "tool0"}, r"ee_frame 'tool0' is not a link"),
        ({}, {"joints": ["j1", "j9"]}, r"joints: 'j9' is not a movable joint of the file; its movable joints: j1, j2, f"),
        ({}, {"joints": ["j1", "f"]}, r"joints: 'f' is prismatic"),
    ]
    for flags, mapping, message in cases:
        path = write_urdf(tmp_path, **flags)
        with pytest.raises(RobotError, match=message):
            load_robot({"file": str(path), **mapping})
    # from the command line: one line, exit 2, no traceback
    bad = write_urdf(tmp_path, effort=False)
    p = subprocess.run([sys.executable, "-m", "harness.cli.main", "info", "--robot", str(bad)], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert 'joint "j1" has no torque limit' in p.stderr


def test_hil_info_prints_what_was_read():
    p = subprocess.run([sys.executable, "-m", "harness.cli.main", "info", "--robot", str(PANDA)], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "robot panda: 7 joints, end effector 'panda_hand_tcp'" in p.stdout
    assert "panda_joint4" in p.stdout and "locked: panda_finger_joint1, panda_finger_joint2" in p.stdout


MJCF = """<mujoco model="slider_arm">
  <compiler angle="radian"/>
  <option gravity="0 0 {g}"/>
  <worldbody>
    <body name="b1" pos="0 0 0.1">
      <joint name="h1" type="hinge" axis="0 0 1" range="-2 2" armature="0.05" damping="0.5"/>
      <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" mass="1"/>
      <body name="b2" pos="0.3 0 0" quat="0.7071068 0.7071068 0 0">
        <joint name="h2" type="hinge" axis="0 0 1" pos="0.02 0 0" range="-2 2"/>
        <geom type="capsule" fromto="0 0 0 0.25 0 0" size="0.025" mass="0.7"/>
        <site name="tool" pos="0.25 0 0"/>
        <body name="jaw" pos="0.25 0 0">
          <joint name="grip" type="slide" axis="1 0 0" range="0 0.03"/>
          <geom type="box" size="0.01 0.01 0.01" mass="0.1"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="h1" gear="2" ctrlrange="-10 10" ctrllimited="true"/>
    <motor joint="h2" forcerange="-6 6" forcelimited="true"/>
    <position joint="grip" ctrlrange="0 0.03"/>
  </actuator>
</mujoco>
"""


def test_an_mjcf_arm_keeps_armature_locks_its_slide_and_refuses_other_gravity(tmp_path):
    f = tmp_path / "slider.xml"
    f.write_text(MJCF.format(g=-9.81))
    spec = {"file": str(f), "ee_frame": "tool", "limits": {"h1": {"dq_max": 3}, "h2": {"dq_max": 4}}}
    r = load_robot(spec)
    assert r.joint_names == ("h1", "h2") and r.ee_frame == "tool"
    np.testing.assert_array_equal(r.tau_max, [20, 6])  # ctrl range x gear; the force range
    assert any("damping 0.5 left out" in n for n in r.notes)
    m1 = mass_matrix(pin_robot(r), np.zeros(2))[0, 0]
    # the armature is in M(q): the same arm without it is lighter at joint h1 by exactly that much
    f2 = tmp_path / "slider_noarm.xml"
    f2.write_text(MJCF.format(g=-9.81).replace(' armature="0.05"', ""))
    r2 = load_robot({**spec, "file": str(f2)})
    assert m1 - mass_matrix(pin_robot(r2), np.zeros(2))[0, 0] == pytest.approx(0.05, abs=1e-9)
    # the written file always has Earth's gravity: a source that says otherwise disagrees, and is refused
    f3 = tmp_path / "slider_moon.xml"
    f3.write_text(MJCF.format(g=-1.62))
    with pytest.raises(RobotError, match=r"disagree on g\(q\) at joint 'h[12]'"):
        load_robot({**spec, "file": str(f3)})
    with pytest.raises(RobotError, match=r'joint "h1" has no velocity limit \(MJCF has no element for it\)'):
        load_robot({"file": str(f), "ee_frame": "tool"})


def test_a_scenario_takes_a_robot_mapping_and_names_its_bad_fields(tmp_path):
    (tmp_path / "panda.urdf").write_text(PANDA.read_text())
    base = yaml.safe_load((ROOT / "scenarios/computed_torque.yaml").read_text())
    sc = tmp_path / "s.yaml"
    sc.write_text(yaml.safe_dump({**base, "robot": {"file": "panda.urdf", "joints": ["panda_joint1", "panda_joint2",
                                                                                      "panda_joint4"]}}))
    loaded = load_scenario(sc, robots=load_robot)
    assert loaded.robot.file == str(tmp_path / "panda.urdf") and load_robot(loaded.robot).nq == 3
    sc.write_text(yaml.safe_dump({**base, "robot": {"file": "panda.urdf", "ee_link": "x"}}))
    with pytest.raises(ScenarioError, match=r"field robot: .*ee_link: Extra inputs are not permitted"):
        load_scenario(sc, robots=load_robot)
