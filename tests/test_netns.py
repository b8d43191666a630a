"""Multi-host for real: the plant and the controller on two "hosts" (network namespaces joined by a veth pair,
addresses from 198.18.0.0/15, the benchmarking range), talking only through a Zenoh router, driven by ``hil run``
with a Zenoh config file.

Host A holds the router, the runner (``hil run`` under ``ip netns exec A``) and the plant; host B the controller
(``HIL_NETNS_CONTROLLER=B``: the runner starts it under ``ip netns exec B``, harness.run.runner._spawn). Neither
namespace can reach the other's loopback, so the run works only if the router carries every message.
"""

from __future__ import annotations

import os
import random
import shutil
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from harness.log.reader import read_log
from tests.test_closed_loop import write_scenario

HIL = [sys.executable, "-m", "harness.cli.main"]
ROUTER = """
import sys, time, zenoh
conf = zenoh.Config.from_json5('{mode: "router", listen: {endpoints: ["tcp/%s:7447"]}, scouting: {multicast: {enabled: false}}}')
s = zenoh.open(conf)
print("up", flush=True)
time.sleep(300)
"""


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)


def _why_no_netns() -> str | None:
    if not sys.platform.startswith("linux"):
        return "network namespaces are Linux only"
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    if os.geteuid() != 0:
        return "making network namespaces needs root (CAP_SYS_ADMIN)"
    probe = f"hil-probe-{uuid.uuid4().hex[:6]}"
    r = _ip("netns", "add", probe)
    if r.returncode != 0:
        return f"ip netns add failed here: {r.stderr.strip()}"
    _ip("netns", "del", probe)
    return None


WHY = _why_no_netns()
pytestmark = pytest.mark.skipif(WHY is not None, reason=f"no network namespaces: {WHY}")


@pytest.fixture
def two_hosts():
    tag = uuid.uuid4().hex[:6]
    a, b = f"hil-a-{tag}", f"hil-b-{tag}"
    net = random.randrange(0, 256)
    addr_a, addr_b = f"198.18.{net}.1", f"198.18.{net}.2"
    steps = [("netns", "add", a), ("netns", "add", b),
             ("link", "add", f"hv{tag}a", "type", "veth", "peer", "name", f"hv{tag}b"),
             ("link", "set", f"hv{tag}a", "netns", a), ("link", "set", f"hv{tag}b", "netns", b),
             ("-n", a, "addr", "add", f"{addr_a}/30", "dev", f"hv{tag}a"),
             ("-n", b, "addr", "add", f"{addr_b}/30", "dev", f"hv{tag}b"),
             ("-n", a, "link", "set", f"hv{tag}a", "up"), ("-n", b, "link", "set", f"hv{tag}b", "up"),
             ("-n", a, "link", "set", "lo", "up"), ("-n", b, "link", "set", "lo", "up")]
    try:
        for s in steps:
            r = _ip(*s)
            assert r.returncode == 0, f"ip {' '.join(s)}: {r.stderr}"
        yield a, b, addr_a, addr_b
    finally:
        _ip("netns", "del", a)  # takes its end of the veth pair, and so the pair, with it
        _ip("netns", "del", b)


def _netns_inode(name: str) -> int:
    return os.stat(f"/run/netns/{name}").st_ino


def _process(marker: bytes, module: bytes) -> int | None:
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if module in cmd and any(marker in c for c in cmd):
            return int(d.name)
    return None


def test_plant_and_controller_on_two_hosts_through_a_router(tmp_path, two_hosts):
    a, b, addr_a, addr_b = two_hosts
    router = subprocess.Popen(["ip", "netns", "exec", a, sys.executable, "-c", ROUTER % addr_a], stdout=subprocess.PIPE,
                              text=True)
    try:
        assert router.stdout.readline().strip() == "up"
        conf = tmp_path / "client.json5"
        conf.write_text('{mode: "client", connect: {endpoints: ["tcp/%s:7447"]}, scouting: {multicast: {enabled: false}}}'
                        % addr_a)
        scenario = write_scenario(tmp_path, duration_s=2.0)
        out = tmp_path / "runs"
        env = {**os.environ, "HIL_NETNS_CONTROLLER": b}
        run = subprocess.Popen(["ip", "netns", "exec", a, *HIL, "run", str(scenario), "--zenoh-config", str(conf),
                                "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        where: dict[str, int] = {}
        deadline = time.monotonic() + 60
        while len(where) < 2 and run.poll() is None and time.monotonic() < deadline:
            for node, module in (("plant", b"plant_sim"), ("controller", b"controller")):
                pid = where.get(node) or _process(str(out).encode(), module)
                if pid:
                    try:
                        where[node] = os.stat(f"/proc/{pid}/ns/net").st_ino
                    except OSError:
                        pass
            time.sleep(0.05)
        stdout, stderr = run.communicate(timeout=120)
    finally:
        router.kill()
        router.wait()
    assert run.returncode == 0, stdout + stderr
    assert where == {"plant": _netns_inode(a), "controller": _netns_inode(b)}, where  # each on its own host
    assert f"via {conf}" in stderr  # the config file, not loopback links
    log = next(out.glob("*/run.mcap"))
    lg = read_log(log)
    assert len(lg.states.seq) == 200
