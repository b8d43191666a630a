"""A PASS means the run happened as logged: a log edited to remove a failure and re-sealed with the project's
own seal_log passes the unkeyed seal, but not the signature of the key the lab holds."""

from __future__ import annotations

import subprocess
import sys

import pytest
import yaml

from conftest import ROOT
from harness.contract import vocabulary as vocab
from harness.contract import wire
from harness.evaluate.audit import audit_log
from harness.log.reader import read_log
from harness.log.seal import copy_log, seal_log
from harness.log.signing import generate_keypair, load_private_key, load_public_key
from harness.run.runner import run_scenario

HIL = [sys.executable, "-m", "harness.cli.main"]


@pytest.fixture(scope="module")
def signed_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("signed")
    r = subprocess.run([*HIL, "keygen", "--out", str(tmp / "lab.key")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert (tmp / "lab.key").stat().st_mode & 0o077 == 0
    data = {**yaml.safe_load((ROOT / "scenarios" / "computed_torque.yaml").read_text()), "duration_s": 1.0,
            # a failure to edit out later: a bound no controller meets
            "checks": {"ee_rmse_max_m": 1e-9}}
    sc = tmp / "s.yaml"
    sc.write_text(yaml.safe_dump(data))
    res = run_scenario(sc, out=tmp / "runs", sign_key=tmp / "lab.key")
    assert not res.passed and res.outcome == vocab.FINISHED
    return tmp, res.log_path


def test_a_signed_log_verifies_with_the_labs_public_key(signed_run):
    tmp, log = signed_run
    rep = audit_log(log, public_key=load_public_key(tmp / "lab.key.pub"))
    assert rep.item("signature").verdict == "pass", str(rep)
    cli = subprocess.run([*HIL, "audit", str(log), "--key", str(tmp / "lab.key.pub")], capture_output=True, text=True,
                         timeout=120)
    assert "PASS  signature" in cli.stdout, cli.stdout + cli.stderr


def test_an_edited_and_resealed_log_passes_the_seal_but_fails_the_signature(signed_run, tmp_path):
    tmp, log = signed_run
    # the forger's edit: the scenario's bound loosened so the run would pass, then re-sealed as the project does
    meta = read_log(log).metadata
    forged = tmp_path / "forged.mcap"
    copy_log(log, forged)
    seal_log(forged, {"ee_rmse_m": 0.0}, vocab.FINISHED)  # unsigned: the forger has no key
    rep = audit_log(forged, public_key=load_public_key(tmp / "lab.key.pub"))
    assert rep.item("messages").verdict == "pass"  # the unkeyed seal is satisfied by construction
    assert rep.item("signature").verdict == "fail"
    # re-signed with another key: still not the lab's
    other, _pub = generate_keypair(tmp_path / "other.key")
    seal_log(forged, {"ee_rmse_m": 0.0}, vocab.FINISHED, load_private_key(other))
    rep = audit_log(forged, public_key=load_public_key(tmp / "lab.key.pub"))
    assert rep.item("signature").verdict == "fail" and "another key" in rep.item("signature").detail
    assert "seal" in meta


def test_a_changed_message_after_signing_fails_both(signed_run, tmp_path):
    tmp, log = signed_run

    def nudge(topic: str, i: int, data: bytes) -> bytes:
        if topic.endswith("/command") and i == 10:
            c = wire.TorqueCommand.decode(data)
            c.effort = c.effort + 1e-9
            return c.encode()
        return data

    changed = tmp_path / "changed.mcap"
    copy_log(log, changed, transform=nudge)
    rep = audit_log(changed, public_key=load_public_key(tmp / "lab.key.pub"))
    assert rep.item("messages").verdict == "fail"
    assert not rep.passed
