"""Controllers from outside the harness: the example plug-in package (examples/plugin_controller, installed by
make test) runs from scenarios, by entry and as a kind of its own, with no edit to the harness."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from conftest import ROOT
from controller.process import recompute_commands
from harness.contract.errors import ScenarioError
from harness.contract.scenario import load_scenario
from harness.evaluate.audit import audit_log
from harness.model.robots import load_robot
from harness.run.runner import run_scenario

BASE = yaml.safe_load((ROOT / "scenarios" / "computed_torque.yaml").read_text())


def _scenario(tmp_path: Path, controller: dict) -> Path:
    p = tmp_path / "plugin.yaml"
    p.write_text(yaml.safe_dump({**BASE, "duration_s": 2.0, "controller": controller,
                                 "checks": {"ee_rmse_max_m": 0.02}}))
    return p


@pytest.mark.parametrize("controller", [
    {"kind": "python", "entry": "hil_example_pd:JointPd", "params": {"kp": 60}},
    {"kind": "joint_pd", "kp": 60},
], ids=["entry", "entry-point kind"])
def test_a_plug_in_runs_from_a_scenario_and_audits_bit_for_bit(tmp_path, controller):
    r = run_scenario(_scenario(tmp_path, controller), out=tmp_path / "runs")
    assert r.outcome == "finished" and not r.problems
    checks = {c.name: c for c in r.checks}
    assert checks["ee_rmse"].verdict == "pass" and checks["ee_rmse"].value < 0.02
    if controller["kind"] == "python":
        assert r.scenario.controller.params == {"kp": 60.0, "kd": 3.0}  # the class's defaults filled in
    rep = audit_log(r.log_path, recompute=recompute_commands)
    assert rep.item("commands").verdict == "pass" and "bit for bit" in rep.item("commands").detail


@pytest.mark.parametrize("controller, field, says", [
    ({"kind": "python", "entry": "hil_example_pd:JointPd", "params": {"kp": -1}}, "controller.params.kp", "greater than 0"),
    ({"kind": "python", "entry": "hil_example_pd:JointPd", "params": {"kq": 1}}, "controller.params.kq", "Extra inputs"),
    ({"kind": "python", "entry": "no_such_pkg.mod:X"}, "controller.entry", "cannot import no_such_pkg.mod"),
    ({"kind": "python", "entry": "hil_example_pd:Nope"}, "controller.entry", "has no Nope"),
    ({"kind": "python", "entry": "hil_example_pd"}, "controller.entry", "expected 'package.module:Class'"),
    ({"kind": "joint_pd", "kp": 0}, "controller.kp", "greater than 0"),
])
def test_plug_in_options_are_validated_by_the_plug_in_and_errors_name_file_and_field(tmp_path, controller, field, says):
    p = _scenario(tmp_path, controller)
    with pytest.raises(ScenarioError) as e:
        load_scenario(p, robots=load_robot)
    msg = str(e.value)
    assert str(p) in msg and f"field {field}" in msg and says in msg, msg


def test_a_kind_loads_its_own_module_even_when_another_plug_in_is_broken(tmp_path, monkeypatch):
    from importlib import metadata

    from harness.contract import controllers

    (tmp_path / "hil_fake_kind.py").write_text(
        "from typing import Literal\n"
        "from harness.contract.controllers import ControllerConfig, register_controller\n"
        "class FakeConfig(ControllerConfig):\n    kind: Literal['fake_kind'] = 'fake_kind'\n"
        "@register_controller(FakeConfig)\nclass Fake:\n    pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    eps = [metadata.EntryPoint("broken", "hil_no_such_module_anywhere", controllers.ENTRY_POINT_GROUP),
           metadata.EntryPoint("fake_kind", "hil_fake_kind", controllers.ENTRY_POINT_GROUP)]
    monkeypatch.setattr(controllers.metadata, "entry_points",
                        lambda group, name=None: [e for e in eps if e.group == group and name in (None, e.name)])
    monkeypatch.setattr(controllers, "_discovered", False)
    monkeypatch.setattr(controllers, "_REGISTRY", dict(controllers._REGISTRY))
    monkeypatch.setattr(controllers, "_BROKEN", {})
    assert controllers.registration("fake_kind").implementation.__name__ == "Fake"
    assert "fake_kind" in controllers.controller_kinds() and "broken" not in controllers.controller_kinds()
    # the broken kind itself: refused by name with why, the error a scenario's field reports (no traceback)
    with pytest.raises(ValueError, match=r"controller kind 'broken' is installed but its module does not import "
                                         r"\(entry point 'hil_no_such_module_anywhere': ModuleNotFoundError"):
        controllers.registration("broken")
    p = tmp_path / "broken.yaml"
    p.write_text("name: broken\nduration_s: 1\ncontroller: {kind: broken}\npath: {kind: hold}\n")
    with pytest.raises(ScenarioError, match="field controller.*module does not import"):
        load_scenario(p, robots=load_robot)


def test_a_kind_whose_class_builds_something_else_than_a_controller_is_refused_by_name(monkeypatch):
    from typing import Literal

    from controller.factory import make_controller
    from harness.contract import controllers

    monkeypatch.setattr(controllers, "_REGISTRY", dict(controllers._REGISTRY))

    class DuckConfig(controllers.ControllerConfig):
        kind: Literal["duck_kind"] = "duck_kind"

    @controllers.register_controller(DuckConfig)
    class Duck:  # has a step, but is no controller.base.Controller: the process reads info, events, latency_aware
        @classmethod
        def from_config(cls, config, robot, **_kw):
            return cls()

        def step(self, q, dq, q_ref, dq_ref, ddq_ref, k=0):
            return q

    says = r"kind 'duck_kind': .*Duck\.from_config made a Duck, not a controller\.base\.Controller"
    with pytest.raises(TypeError, match=says):
        make_controller(DuckConfig(), load_robot("serial_3r"))
