"""Access to the arm, proven live: a run through a Zenoh router configured from fr3_bridge/zenoh/ (mutual TLS and
access control on certificate names), with strangers putting commands on the run's namespace all along.

With the ACL, nothing a stranger sends reaches anyone: the plant counts no refused command and the recorder no
forged sample, while the controller's commands drive the run to a pass. The same run with the router's ACL
switched off lets the lab-certified strangers through (the plant and the recorder count them): that is what
shows the first case can fail. Certificates from another CA, or none, never get past TLS either way.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml

from conftest import ROOT
from harness.contract import vocabulary as vocab
from harness.evaluate.checks import plant_final_status
from harness.log.reader import read_log
from harness.run.runner import run_scenario
from harness.transport.session import free_port
from tests._zenoh_lab import CertificateAuthority, router

RECIPES = ROOT / "fr3_bridge" / "zenoh"
CT = ROOT / "scenarios" / "computed_torque.yaml"

# A process that opens its own session from a config file and puts forged commands (unsigned, and signed with a
# key of its own) on NS/command until it is killed; it says on stdout whether its session opened and how much it
# put. A session that does not open is retried: a stranger keeps trying for the whole run.
STRANGER = """
import json, sys, time
import numpy as np
import zenoh
from harness.contract import auth, wire

config, ns = sys.argv[1], sys.argv[2]
while True:
    try:
        session = zenoh.open(zenoh.Config.from_file(config))
        break
    except Exception as exc:
        print(json.dumps({"refused": str(exc)[:300]}), flush=True)
        time.sleep(0.2)
print(json.dumps({"opened": True}), flush=True)
key = wire.key(ns, wire.COMMAND)
pub = session.declare_publisher(key)
wrong = auth.new_key()
i = 0
while True:
    payload = wire.TorqueCommand(time.time_ns(), i, np.array([40.0, -40.0, 40.0])).encode()
    seq = 2**20 + i
    pub.put(payload, attachment=wire.seq_attachment(seq) if i % 2 else auth.signed_attachment(wrong, key, seq, payload))
    i += 1
    if i % 20 == 0:
        print(json.dumps({"puts": i}), flush=True)
    time.sleep(0.01)
"""

# who tries, with which client file (see _lab); "opens" = whether TLS lets it in at all
STRANGERS = {
    "another CA": False,  # CN hil-controller, the name allowed to command, but signed by a CA the router does not trust
    "no certificate": False,  # the controller's file without a certificate: mutual TLS refuses it
    "hil-stranger": True,  # a lab certificate with a name the ACL does not know
    "fr3-bridge": True,  # a lab certificate with the plant's name, which may put states but not commands
}


def _replace(text: str, old: str, new: str, path: Path) -> str:
    """``text`` with ``old`` replaced, which must be there: a recipe that changed must not silently go untested."""
    assert old in text, f"{path} no longer contains {old!r}"
    return text.replace(old, new)


def _from_recipe(recipe: str, out: Path, tls: Path, port: int, edit=lambda s: s) -> Path:
    """A copy of fr3_bridge/zenoh/``recipe`` with the test's certificates and router address."""
    src = RECIPES / recipe
    text = _replace(src.read_text(), "/etc/hil/tls/", f"{tls}/", src)
    text = text.replace("tls/0.0.0.0:7447", f"tls/127.0.0.1:{port}").replace(
        "tls/lab-router.example:7447", f"tls/localhost:{port}")
    out.write_text(edit(text))
    return out


@dataclass
class Lab:
    router: Path
    nodes: dict[str, str]  # node -> client config file, as run_scenario takes them
    strangers: dict[str, Path]
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)
    outputs: dict[str, Path] = field(default_factory=dict)


def _lab(tmp_path: Path, acl: bool) -> Lab:
    tls, other, conf = tmp_path / "tls", tmp_path / "other-ca", tmp_path / "conf"
    conf.mkdir()
    ca = CertificateAuthority(tls, "lab")
    ca.issue("hil-router", "router")  # SANs localhost and 127.0.0.1: the address the clients dial
    for cn in ("hil-runner", "hil-controller", "fr3-bridge"):
        ca.issue(cn)
    ca.issue("hil-stranger", "stranger")
    ca.issue("fr3-bridge", "stranger-bridge")  # a second certificate with the bridge's name
    CertificateAuthority(other, "other").issue("hil-controller", "forged")
    port = free_port()
    acl_switch = "enabled: true,  // false: no access control"

    def router_edit(text: str) -> str:
        return text if acl else _replace(text, acl_switch, "enabled: false,  //", RECIPES / "router_acl.json5")

    def with_cert(cert: Path, key: Path):
        def edit(text: str) -> str:
            text = _replace(text, f"{tls}/hil-controller-cert.pem", str(cert), RECIPES / "controller_client.json5")
            return _replace(text, f"{tls}/hil-controller-key.pem", str(key), RECIPES / "controller_client.json5")
        return edit

    def without_cert(text: str) -> str:
        text = re.sub(r"\n\s*connect_(certificate|private_key): [^\n]*", "", text)
        return _replace(text, "enable_mtls: true", "enable_mtls: false", RECIPES / "controller_client.json5")

    def stranger(name: str, edit) -> Path:
        return _from_recipe("controller_client.json5", conf / f"stranger-{name.replace(' ', '-')}.json5", tls, port,
                            edit)

    return Lab(
        router=_from_recipe("router_acl.json5", conf / "router.json5", tls, port, router_edit),
        nodes={vocab.RUNNER: str(_from_recipe("runner_client.json5", conf / "runner.json5", tls, port)),
               vocab.PLANT: str(_from_recipe("bridge_client.json5", conf / "plant.json5", tls, port)),
               vocab.CONTROLLER: str(_from_recipe("controller_client.json5", conf / "controller.json5", tls, port))},
        strangers={
            "another CA": stranger("another CA", with_cert(other / "forged-cert.pem", other / "forged-key.pem")),
            "no certificate": stranger("no certificate", without_cert),
            "hil-stranger": stranger("hil-stranger", with_cert(tls / "stranger-cert.pem", tls / "stranger-key.pem")),
            "fr3-bridge": stranger("fr3-bridge", with_cert(tls / "stranger-bridge-cert.pem",
                                                           tls / "stranger-bridge-key.pem")),
        },
    )


def _reports(path: Path) -> list[dict]:
    """A stranger's complete lines so far; anything but its JSON (a traceback) kept as text for the assertion."""
    out = []
    for line in path.read_text().split("\n")[:-1]:  # the last piece may be a line still being written
        try:
            out.append(json.loads(line))
        except ValueError:
            out.append({"output": line})
    return out


def _start_strangers(lab: Lab, ns: str, tmp_path: Path) -> None:
    """Every stranger running, each past its first attempt, before the plant and controller are started."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    for name, conf in lab.strangers.items():
        out = lab.outputs[name] = tmp_path / f"stranger-{name.replace(' ', '-')}.out"
        with open(out, "w") as f:
            lab.procs[name] = subprocess.Popen([sys.executable, "-c", STRANGER, str(conf), ns], stdout=f,
                                               stderr=subprocess.STDOUT, cwd=ROOT, env=env)
    deadline = time.monotonic() + 20
    for name, out in lab.outputs.items():
        while time.monotonic() < deadline:
            reports = _reports(out)
            if any("puts" in r for r in reports) or (not STRANGERS[name] and any("refused" in r for r in reports)):
                break
            time.sleep(0.05)


@pytest.mark.parametrize("acl", [True, False], ids=["acl", "acl removed"])
def test_only_the_certified_controller_reaches_the_arm_through_the_router(tmp_path: Path, acl: bool) -> None:
    data = {**yaml.safe_load(CT.read_text()), "duration_s": 1.0}
    scenario = tmp_path / "s.yaml"
    scenario.write_text(yaml.safe_dump(data))
    lab = _lab(tmp_path, acl)

    def say(line: str) -> None:
        m = re.search(r" on (hil/\S+) via ", line)
        if m:
            _start_strangers(lab, m.group(1), tmp_path)

    with router(lab.router):
        try:
            r = run_scenario(scenario, out=tmp_path / "runs", zenoh_config=lab.nodes, say=say)
        finally:
            for p in lab.procs.values():
                p.kill()
                p.wait()
    reports = {name: _reports(out) for name, out in lab.outputs.items()}
    for name, opens in STRANGERS.items():
        opened = any(rep.get("opened") for rep in reports[name])
        assert opened == opens, (name, reports[name][-3:])
        if opens:  # it did put, the whole run long
            assert max(rep.get("puts", 0) for rep in reports[name]) >= 40, (name, reports[name][-3:])
        else:
            assert any("refused" in rep for rep in reports[name]), name

    log = read_log(r.log_path)
    final = plant_final_status(log)
    forged_seen = int(log.metadata["recorder"]["samples_unauthenticated"])
    assert r.outcome == vocab.FINISHED, r.problems
    assert len(log.commands) == r.scenario.n_steps  # the controller's commands all arrived, through the router
    if acl:
        assert final.commands_unauthenticated == 0 and final.commands_rejected == 0  # nothing else ever arrived
        assert forged_seen == 0
        assert r.passed, (r.problems, [(c.name, c.verdict, c.value) for c in r.checks])
    else:  # the same strangers, the same certificates: without the ACL their commands reach the plant
        assert final.commands_unauthenticated > 0
        assert forged_seen > 0
        assert not r.passed


def test_the_runners_liveliness_passes_the_acl_and_nobody_else_can_fake_it(tmp_path: Path) -> None:
    """Plant and controller stop when the runner's liveliness token goes: the ACL must let the runner's through
    (or that guard would silently never fire), and drop one declared by anyone else (who could stop a run)."""
    import zenoh

    from harness.contract import wire

    lab = _lab(tmp_path, acl=True)
    seen: list[tuple[str, zenoh.SampleKind]] = []
    with router(lab.router):
        sessions = {n: zenoh.open(zenoh.Config.from_file(f)) for n, f in lab.nodes.items()}
        try:
            sessions[vocab.PLANT].liveliness().declare_subscriber(
                "hil/**", lambda s: seen.append((str(s.key_expr), s.kind)), history=True)
            forged = sessions[vocab.CONTROLLER].liveliness().declare_token(wire.liveliness_key("hil/run_b",
                                                                                                vocab.RUNNER))
            token = sessions[vocab.RUNNER].liveliness().declare_token(wire.liveliness_key("hil/run_a", vocab.RUNNER))
            deadline = time.monotonic() + 5
            while not seen and time.monotonic() < deadline:
                time.sleep(0.05)
            token.undeclare()
            forged.undeclare()
            while len(seen) < 2 and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.3)  # for anything else to show up
        finally:
            for s in sessions.values():
                s.close()
    assert seen == [("hil/run_a/alive/runner", zenoh.SampleKind.PUT), ("hil/run_a/alive/runner", zenoh.SampleKind.DELETE)]
