"""A Zenoh configuration file points every process at a router instead of the loopback peer links; each process
may have its own."""

from __future__ import annotations

import subprocess
import sys

import pytest

from harness.contract import vocabulary as vocab
from harness.contract.errors import ConfigError
from harness.log.reader import read_log
from harness.run.runner import run_scenario
from harness.transport.session import ENV_CONFIG, free_port, node_configs
from tests._zenoh_lab import router
from tests.test_closed_loop import ROOT, write_scenario


def test_run_through_a_router_with_a_config_file(tmp_path):
    port = free_port()
    router_conf = tmp_path / "router.json5"
    router_conf.write_text('{mode: "router", listen: {endpoints: ["tcp/127.0.0.1:%d"]}, '
                           'scouting: {multicast: {enabled: false}}}' % port)
    with router(router_conf):
        conf = tmp_path / "client.json5"
        text = (ROOT / "config/zenoh/client.json5").read_text()
        conf.write_text(text.replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{port}"))
        r = run_scenario(write_scenario(tmp_path, duration_s=1.0), out=tmp_path, zenoh_config=str(conf))
        assert r.outcome == vocab.FINISHED and r.passed, r.problems
        assert len(read_log(r.log_path).states.seq) == 100


def test_each_process_may_have_its_own_config_file(tmp_path, monkeypatch):
    monkeypatch.delenv(ENV_CONFIG, raising=False)
    assert node_configs(None) == {} and node_configs([]) == {}  # loopback peer links
    every = {"runner": "a.json5", "plant": "a.json5", "controller": "a.json5"}
    assert node_configs("a.json5") == every
    assert node_configs(["a.json5", "plant=b.json5"]) == {**every, "plant": "b.json5"}  # a bare FILE: the others'
    assert node_configs({"runner": "r", "plant": "p", "controller": "c"}) == {"runner": "r", "plant": "p",
                                                                              "controller": "c"}
    monkeypatch.setenv(ENV_CONFIG, "env.json5")
    assert node_configs(None) == {n: "env.json5" for n in every}
    for bad, why in [(["plant=b.json5"], "no file for runner, controller"), (["a", "b"], "two files"),
                     (["plnat=b.json5"], "unknown node 'plnat'"), (["plant=a", "plant=b"], "plant is given twice")]:
        with pytest.raises(ConfigError, match=why):
            node_configs(bad)


def test_hil_run_takes_a_config_per_node_and_names_what_is_wrong(tmp_path):
    good = tmp_path / "good.json5"
    good.write_text('{mode: "client"}')
    scenario = write_scenario(tmp_path, duration_s=1.0)
    for flags, why in [(["plant=" + str(good)], "no file for runner, controller"),
                       (["runner=" + str(good), "plant=" + str(tmp_path / "missing.json5"), "controller=" + str(good)],
                        "missing.json5: no such file")]:
        args = [a for f in flags for a in ("--zenoh-config", f)]
        r = subprocess.run([sys.executable, "-m", "harness.cli.main", "run", str(scenario), *args, "--out",
                            str(tmp_path / "runs")], capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and why in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "runs").exists()
