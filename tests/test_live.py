"""hil run --live and hil replay --live: a WebSocket client of our own (the websockets library speaking the
Foxglove protocol, not the SDK) watches a real realtime run and a replay; what it gets is decoded with rosbags
and compared with the log."""

from __future__ import annotations

import asyncio
import json
import os
import re
import struct
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import websockets
import yaml
from rosbags.typesys import Stores, get_typestore

from harness.contract import wire
from harness.log.reader import read_log
from harness.present import live
from harness.transport.session import free_port

ROOT = Path(__file__).resolve().parent.parent
LAYOUT = ROOT / "docs/foxglove/hil.json"
# the Foxglove WebSocket protocol: the SDK names it foxglove.sdk.v1, the same protocol as foxglove.websocket.v1
# (the name the older servers gave it); a client offers both, as the Foxglove app does
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
TYPES = get_typestore(Stores.ROS2_HUMBLE)
MESSAGE_DATA = 0x01  # server -> client binary opcode: u8 op, u32 subscription id, u64 log time, payload


class Watched:
    def __init__(self) -> None:
        self.channels: dict[int, dict] = {}
        self.messages: dict[str, list[bytes]] = defaultdict(list)

    def topics(self) -> set[str]:
        return {c["topic"] for c in self.channels.values()}

    def schema_of(self, topic: str) -> dict:
        return next(c for c in self.channels.values() if c["topic"] == topic)


async def _watch(port: int, proc: subprocess.Popen, timeout_s: float) -> Watched:
    """Connect (retrying until the server listens), subscribe to every channel as it is advertised, collect
    every message until the server goes away."""
    seen = Watched()
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, max_size=None)
            break
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"no live server on {port}: {proc.communicate()[1][-2000:]}")
            await asyncio.sleep(0.02)
    assert ws.subprotocol in SUBPROTOCOLS
    try:
        while time.monotonic() < deadline:
            try:
                frame = await asyncio.wait_for(ws.recv(), 1.0)
            except asyncio.TimeoutError:
                continue
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "advertise":
                    new = [c for c in op["channels"] if c["id"] not in seen.channels]
                    seen.channels.update({c["id"]: c for c in new})
                    await ws.send(json.dumps({"op": "subscribe",
                                              "subscriptions": [{"id": c["id"], "channelId": c["id"]} for c in new]}))
            elif frame[0] == MESSAGE_DATA:
                sub_id = struct.unpack_from("<I", frame, 1)[0]
                seen.messages[seen.channels[sub_id]["topic"]].append(bytes(frame[13:]))
    except websockets.ConnectionClosed:
        pass
    return seen


def _hil(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "harness.cli.main", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})


@pytest.fixture(scope="module")
def watched_run(tmp_path_factory) -> tuple[Watched, Path]:
    tmp = tmp_path_factory.mktemp("live")
    data = yaml.safe_load((ROOT / "scenarios/computed_torque.yaml").read_text())
    data.update(name="watched", clock="realtime", duration_s=2.0, watchdog_ms=200,
                disturbances=[{"kind": "joint_torque", "torque": 2.0, "onset_s": 1.0}])
    data.pop("checks")
    sc = tmp / "watched.yaml"
    sc.write_text(yaml.safe_dump(data))
    port = free_port()
    proc = _hil("run", str(sc), "--out", str(tmp), "--live", f"127.0.0.1:{port}")
    seen = asyncio.run(_watch(port, proc, 120.0))
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, out + err
    (log_path,) = tmp.glob("watched-*/run.mcap")
    return seen, log_path


def test_a_live_client_gets_every_channel_and_the_states_decode_to_the_logs(watched_run):
    seen, log_path = watched_run
    log = read_log(log_path)
    assert seen.topics() == set(live.topics())
    for channel, cls in wire.CHANNEL_TYPES.items():  # the wire's own schemas, and its bytes
        ch = seen.schema_of(live.topic(channel))
        assert (ch["encoding"], ch["schemaName"], ch["schemaEncoding"]) == ("cdr", cls.SCHEMA, "ros2msg")
        assert ch["schema"] == wire.SCHEMAS[cls.SCHEMA]
    states = [TYPES.deserialize_cdr(p, "sensor_msgs/msg/JointState") for p in seen.messages[live.topic(wire.STATE)]]
    assert len(states) >= 0.95 * len(log.states) > 150
    by_stamp = {int(s): i for i, s in enumerate(log.states.stamp_ns)}
    for m in states:
        i = by_stamp[m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec]
        np.testing.assert_array_equal(m.position, log.states.q[i])
        np.testing.assert_array_equal(m.velocity, log.states.dq[i])
        np.testing.assert_array_equal(m.effort, log.states.effort[i])
    commands = seen.messages[live.topic(wire.COMMAND)]
    assert len(commands) >= 0.95 * len(log.commands)
    assert {bytes(p) for p in commands} <= set(_payloads(log_path, "command"))


def test_the_derived_channels_draw_the_arm_its_paths_its_error_and_the_events(watched_run):
    seen, log_path = watched_run
    (urdf, *_) = seen.messages[live.ROBOT_DESCRIPTION]
    text = TYPES.deserialize_cdr(urdf, "std_msgs/msg/String").data
    assert text.startswith("<?xml") and text.count("<joint ") == 3 and 'type="revolute"' in text
    # the pose, torques and error at most 30 a second (the run's 100 states a second: every fourth or so)
    st = read_log(log_path).states
    most = min(len(st), (st.stamp_ns[-1] - st.stamp_ns[0]) / live.DERIVED_PERIOD_NS + 2)
    assert most / 2 <= len(seen.messages[live.TF]) <= most, (len(seen.messages[live.TF]), len(st))
    assert len(seen.messages[live.TORQUE]) == len(seen.messages[live.TF])
    paths = seen.messages[live.EE_PATHS]
    assert len(paths) >= 5  # the reference once a second, the actual path at 10 Hz
    assert any(b"reference" in p for p in paths)
    # the actual path grows a segment at a time, each named once and in order, resent whole for late viewers
    first = [int(m) for p in paths for m in re.findall(rb"actual/(\d+)", p)]
    assert first and sorted(set(first)) == list(range(1, max(first) + 1))
    errors = [json.loads(p)["error_mm"] for p in seen.messages[live.EE_ERROR]]
    assert len(errors) > 0.9 * most / 2 and 0 <= np.median(errors) < 20
    torque = json.loads(seen.messages[live.TORQUE][-1])
    assert torque["limit"] and len(torque["ratio"]) == 3
    logs = seen.messages[live.LOG]
    assert any(b"disturbance_onset" in p for p in logs) and any(b"finished" in p for p in logs)


def test_the_actual_path_keeps_its_newest_points_and_deletes_the_oldest_segments():
    from harness.model.robots import load_robot

    view = live.LiveView(load_robot("serial_3r"), None, port=0)
    view.close()  # the view's own thread stopped: the path is grown here alone
    per = 10
    for k in range(2 * live.PATH_POINTS // per):
        view._fresh = [np.array([k, i, 0.0]) for i in range(per)]
        view._grow_path()
    ids = [seg_id for seg_id, _e, _n in view._segments]
    assert ids[-1] == f"actual/{2 * live.PATH_POINTS // per}"  # the newest kept
    assert live.PATH_POINTS - per - 1 <= view._path_points <= live.PATH_POINTS  # the oldest deleted
    assert view._path_points == sum(n for *_s, n in view._segments)


def test_a_view_that_falls_behind_loses_its_oldest_messages_and_counts_them():
    from harness.model.robots import load_robot

    view = live.LiveView(load_robot("serial_3r"), None, port=0)
    view.close()  # nothing drains it now
    for k in range(live.QUEUE_SAMPLES + 10):
        view.feed(wire.COMMAND, b"m%d" % k, k, k)
    assert view.dropped == 10
    assert view._queue[0][2] == 10  # the oldest went, the newest stay


def test_the_layout_names_its_panels_and_only_topics_a_run_has(watched_run):
    seen, _ = watched_run
    layout = json.loads(LAYOUT.read_text())
    panels = layout["configById"]
    assert {p.split("!")[0] for p in panels} == {"3D", "Plot", "RosOut"}
    assert all(p in json.dumps(layout["layout"]) for p in panels)
    named = set()
    for cfg in panels.values():
        named |= {p["value"].split(".")[0] for p in cfg.get("paths", [])}
        named |= set(cfg.get("topics", {}))
        named |= {cfg[k] for k in ("topicToRender",) if k in cfg}
        named |= {layer["topic"] for layer in cfg.get("layers", {}).values() if "topic" in layer}
    assert {"/hil/state", "/hil/reference", "/hil/ee_error", "/hil/torque", "/hil/ee_paths", "/hil/log",
            "/robot_description"} <= named
    assert named <= seen.topics()


def test_replay_live_shows_the_log_again(watched_run, tmp_path):
    _, log_path = watched_run
    port = free_port()
    proc = _hil("replay", str(log_path), "--speed", "4", "--live", f"127.0.0.1:{port}")
    seen = asyncio.run(_watch(port, proc, 60.0))
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, out + err
    assert seen.messages[live.topic(wire.STATE)] == _payloads(log_path, "state")
    assert seen.messages[live.TF] and seen.messages[live.EE_ERROR]


def test_a_bad_live_address_is_one_line_and_nothing_made(tmp_path):
    proc = _hil("run", str(ROOT / "scenarios/computed_torque.yaml"), "--out", str(tmp_path / "runs"),
                "--live", "nowhere")
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and err.strip().count("\n") == 0 and "--live nowhere: not HOST:PORT" in err, err
    assert not (tmp_path / "runs").exists()


def test_a_taken_live_port_is_refused_before_anything_is_made(tmp_path):
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        proc = _hil("run", str(ROOT / "scenarios/computed_torque.yaml"), "--out", str(tmp_path / "runs"),
                    "--live", f"127.0.0.1:{port}")
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and f"error: --live 127.0.0.1:{port}: cannot listen" in err, err
    assert "Traceback" not in err and not list((tmp_path / "runs").glob("*"))


def _payloads(log_path: Path, channel: str) -> list[bytes]:
    from mcap.reader import make_reader

    with open(log_path, "rb") as f:
        return [bytes(m.data) for _s, c, m in make_reader(f).iter_messages(log_time_order=True)
                if c.topic.endswith("/" + channel)]


def test_in_lockstep_the_batched_records_are_unpacked_for_the_viewer(tmp_path):
    """Lockstep: the states reach the runner only inside the signed batches on NS/records; the view unpacks
    them with the wire's own decoder and shows each on its channel, the commands and references too."""
    data = yaml.safe_load((ROOT / "scenarios/computed_torque.yaml").read_text())
    data.update(name="batched", duration_s=2.0)
    data.pop("checks")
    sc = tmp_path / "batched.yaml"
    sc.write_text(yaml.safe_dump(data))
    port = free_port()
    proc = _hil("run", str(sc), "--out", str(tmp_path), "--live", f"127.0.0.1:{port}")
    seen = asyncio.run(_watch(port, proc, 120.0))
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, out + err
    (log_path,) = tmp_path.glob("batched-*/run.mcap")
    log = read_log(log_path)
    assert int(log.metadata["recorder"]["record_batches"]) > 0
    for channel, n in (("state", len(log.states)), ("command", len(log.commands)), ("reference", len(log.references))):
        got = seen.messages[live.topic(channel)]
        assert len(got) >= 0.95 * n > 150, channel
        assert set(got) <= set(_payloads(log_path, channel)), channel


def test_a_viewer_that_stops_reading_costs_the_run_nothing(tmp_path):
    """A viewer that subscribes to everything and then reads nothing (its TCP window fills, the server's
    backlog for it overflows) and one that vanishes: the realtime run passes, every state in its log."""
    data = yaml.safe_load((ROOT / "scenarios/computed_torque.yaml").read_text())
    data.update(name="stalled", clock="realtime", duration_s=2.0, watchdog_ms=200)
    data.pop("checks")
    sc = tmp_path / "stalled.yaml"
    sc.write_text(yaml.safe_dump(data))
    port = free_port()
    proc = _hil("run", str(sc), "--out", str(tmp_path), "--live", f"127.0.0.1:{port}")

    async def stall() -> None:
        while True:
            try:
                ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, max_queue=1)
                gone = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS)
                break
            except OSError:
                assert proc.poll() is None, proc.communicate()[1][-2000:]
                await asyncio.sleep(0.02)
        while True:
            op = json.loads(await ws.recv())
            if op["op"] == "advertise":
                subs = [{"id": c["id"], "channelId": c["id"]} for c in op["channels"]]
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                await gone.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                break
        await gone.close()
        while proc.poll() is None:  # reads nothing more
            await asyncio.sleep(0.1)

    asyncio.run(stall())
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, out + err
    (log_path,) = tmp_path.glob("stalled-*/run.mcap")
    assert len(read_log(log_path).states) == 200
