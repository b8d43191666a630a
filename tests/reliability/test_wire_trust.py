"""Only the run's processes drive the run: a stray peer on the run's namespace is refused, counted and fails
the run, and the real controller keeps control. Everything here is a real run over Zenoh."""

from __future__ import annotations

import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
import zenoh

from conftest import ROOT
from harness.contract import auth, wire
from harness.contract import vocabulary as vocab
from harness.evaluate.checks import check_log, plant_final_status
from harness.log.reader import read_log
from harness.run.runner import run_scenario
from harness.transport.session import open_session

CT = ROOT / "scenarios" / "computed_torque.yaml"


def _scenario(tmp_path: Path, **change) -> Path:
    data = {**yaml.safe_load(CT.read_text()), "clock": "realtime", "duration_s": 3.0, "watchdog_ms": 200, **change}
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


class _Intruder:
    """A peer that dials the runner's port once the run is up and puts what it is told on the run's namespace."""

    def __init__(self, act) -> None:
        self.act = act
        self.where: tuple[str, int] | None = None
        self.seen = threading.Event()
        self.running = threading.Event()  # the runner said the run is under way
        self.done = threading.Event()
        self.thread: threading.Thread | None = None

    def say(self, line: str) -> None:
        if line.startswith("running "):
            self.running.set()
        m = re.search(r" on (hil/\S+) via tcp/127\.0\.0\.1:(\d+) \(plant: tcp/127\.0\.0\.1:(\d+)\)", line)
        if m:
            self.where = (m.group(1), int(m.group(2)), int(m.group(3)))
            self.thread = threading.Thread(target=self._run, daemon=True)
            self.thread.start()

    def _run(self) -> None:
        ns, port, plant_port = self.where
        try:
            # once the run is under way (the processes' start takes 0.3-2 s, with the machine): dialled before,
            # the plant's port may not listen yet, and Zenoh's retries could link it only after the flood
            if self.running.wait(30):
                s = open_session(port, connect_ports=(plant_port,))  # the runner's port and the plant's
                try:
                    time.sleep(0.3)
                    self.act(s, ns)
                finally:
                    s.close()
        finally:
            self.done.set()


def _flood_commands(s: zenoh.Session, ns: str) -> None:
    """Valid-looking commands with a huge sequence number, unsigned and signed with a wrong key."""
    pub = s.declare_publisher(wire.key(ns, wire.COMMAND))
    wrong = auth.new_key()
    for i in range(100):
        payload = wire.TorqueCommand(time.time_ns(), i, np.array([40.0, -40.0, 40.0])).encode()
        seq = 2**40 + i
        att = wire.seq_attachment(seq) if i % 2 else auth.signed_attachment(wrong, wire.key(ns, wire.COMMAND), seq, payload)
        pub.put(payload, attachment=att)
        time.sleep(0.005)


def _forge_finished(s: zenoh.Session, ns: str) -> None:
    pub = s.declare_publisher(wire.key(ns, wire.STATUS))
    for i in range(5):
        st = wire.Status(time.time_ns(), vocab.PLANT, vocab.FINISHED, detail=vocab.FinalStatus().to_json())
        pub.put(st.encode(), attachment=wire.seq_attachment(10**6 + i))
        time.sleep(0.05)


def test_foreign_commands_are_refused_counted_and_fail_the_run_while_the_controller_keeps_control(tmp_path):
    intruder = _Intruder(_flood_commands)
    r = run_scenario(_scenario(tmp_path), out=tmp_path / "runs", say=intruder.say)
    assert intruder.done.wait(30) and intruder.where is not None
    log = read_log(r.log_path)
    final = plant_final_status(log)
    assert final.commands_unauthenticated > 0  # the plant saw them and refused them
    assert int(log.metadata["recorder"]["samples_unauthenticated"]) >= 90  # not data: counted, not recorded
    assert len(log.commands) == r.scenario.n_steps or len(log.commands) >= 0.95 * r.scenario.n_steps
    assert np.all(np.abs(log.commands.effort) < 39.0)  # no forged torque in the log
    applied = {st.applied_command_seq for _t, _s, st in log.statuses if st.state == vocab.RUNNING}
    assert applied <= set(log.commands.seq.tolist())  # every applied command is one the controller sent
    checks = {c.name: c for c in r.checks}
    assert checks["refused"].verdict == "fail" and checks["refused"].value >= 90
    assert checks["ee_rmse"].verdict == "pass"  # the real controller kept the arm on its path
    assert checks["joint_limits"].verdict == "pass"
    assert not r.passed
    events = [e for _t, _s, e in log.events if e.kind == vocab.COMMAND_UNAUTHENTICATED]
    assert events and events[0].severity == vocab.ERROR and events[0].source == vocab.PLANT


def test_a_forged_finished_status_neither_ends_the_run_nor_makes_it_pass(tmp_path):
    intruder = _Intruder(_forge_finished)
    r = run_scenario(_scenario(tmp_path), out=tmp_path / "runs", say=intruder.say)
    assert intruder.done.wait(30)
    log = read_log(r.log_path)
    assert r.outcome == vocab.FINISHED  # the real plant's end
    assert len(log.states) == r.scenario.n_steps  # ran to the end: 300 of 300 states
    ended = [st for _t, _s, st in log.statuses if st.node == vocab.PLANT and st.state in vocab.ENDED]
    assert len(ended) == 1  # the forged ones are not in the log
    assert {c.name: c for c in r.checks}["refused"].verdict == "fail"
    assert not r.passed


def test_replayed_or_unsigned_messages_never_pass_for_the_run(tmp_path):
    """A log made before run keys has no verification record: the rule says so rather than passing it."""
    r = run_scenario(_scenario(tmp_path, clock="lockstep", duration_s=0.5), out=tmp_path / "runs")
    assert r.passed
    log = read_log(r.log_path)
    log.metadata["recorder"] = {k: v for k, v in log.metadata["recorder"].items() if "unauthenticated" not in k}
    assert {c.name: c for c in check_log(log)}["refused"].verdict == "skip"


@pytest.fixture
def keyed_node():
    """A plant node with a run key, on a hub session the test publishes from: (hub, node, key, ns)."""
    from harness.transport.node import Node
    from harness.transport.session import free_port

    key = auth.new_key()
    port = free_port()
    ns = f"hil/node_{port}"
    hub = open_session(port, hub=True)
    node = Node(vocab.PLANT, ns, port, key=key)
    try:
        yield hub, node, key, ns
    finally:
        node.close()
        hub.close()


@pytest.mark.parametrize("seq", [2**32, 2**63])
def test_a_signed_command_with_an_oversized_sequence_is_refused_not_a_crash(keyed_node, seq):
    from harness.transport.endpoint import PlantEndpoint

    hub, node, key, ns = keyed_node
    ep = PlantEndpoint(node, 3)
    ep.sent_state(0)
    got: list = []
    node.subscribe(wire.COMMAND, got.append)
    time.sleep(0.3)
    pub = hub.declare_publisher(wire.key(ns, wire.COMMAND))
    payload = wire.TorqueCommand(0, 0, np.zeros(3)).encode()
    pub.put(payload, attachment=auth.signed_attachment(key, wire.key(ns, wire.COMMAND), seq, payload))
    deadline = time.monotonic() + 5
    while not got and time.monotonic() < deadline:
        time.sleep(0.01)
    cmd, state_seq = ep.receive(got[0], 0)
    assert cmd is None and state_seq == 0 and ep.counters.commands_rejected == 1


def test_a_node_refuses_a_start_of_another_wire_version(keyed_node):
    import json

    hub, node, key, ns = keyed_node
    time.sleep(0.3)
    pub = hub.declare_publisher(wire.key(ns, wire.STATUS))
    start = wire.Status(0, vocab.RUNNER, vocab.START, detail=json.dumps({"wire": "0"})).encode()
    pub.put(start, attachment=auth.signed_attachment(key, wire.key(ns, wire.STATUS), 0, start))
    assert node.stopped.wait(5) and not node.started.is_set()
    assert "wire version 0" in node.stop_reason and f"speaks {wire.WIRE_VERSION}" in node.stop_reason
