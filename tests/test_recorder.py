"""The recorder, the log reader, recovery and info, with real Zenoh sessions and real processes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import _recorder_helpers as helpers
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from harness.contract import vocabulary as vocab
from harness.contract import wire
from harness.contract.errors import LogError
from harness.log.info import describe
from harness.log.reader import read_log
from harness.log.recorder import Recorder, header_stamp_ns
from harness.log.recover import recover
from harness.transport.session import free_port, open_session

REPO = Path(__file__).resolve().parents[1]
HELPER = Path(helpers.__file__).resolve()
ENV = {**os.environ, "PYTHONPATH": str(REPO)}
STEPS = 200


def expected(steps: range) -> dict[tuple[str, int], bytes]:
    return {(ch, seq): data for k in steps for ch, seq, data in helpers.messages_for_step(k) if ch != helpers.UNKNOWN}


def publish(port: int, ns: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(HELPER), "publish", "--port", str(port), "--ns", ns, *extra], env=ENV)


def messages_in(path: Path) -> dict[tuple[str, int], list]:
    """(channel, sequence) -> [(message, decoded)] read with plain mcap + the ROS 2 decoder."""
    out: dict[tuple[str, int], list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            out.setdefault((channel.topic.rsplit("/", 1)[1], message.sequence), []).append((channel, message, decoded))
    return out


@pytest.fixture()
def hub():
    port = free_port()
    session = open_session(port, hub=True)
    yield port, session
    session.close()


def test_records_a_real_session_byte_for_byte(tmp_path: Path, hub) -> None:
    port, session = hub
    ns = "test/rec"
    path = tmp_path / "run.mcap"
    rec = Recorder(path, session, ns, metadata={"run": {"scenario": "recorder-test", "seed": "7"}},
                   attachments=[("scenario.yaml", b"name: recorder-test\n", "application/yaml")])
    rec.start()
    # the runner publishes its own status on the same session: local samples are recorded too
    local = session.declare_publisher(wire.key(ns, wire.STATUS))
    t_before = time.time_ns()
    pub = publish(port, ns, "--steps", str(STEPS))
    assert pub.wait(60) == 0
    rec.add_metadata("metrics", {"ee_rmse_m": "0.001"})
    rec.add_attachment("notes.txt", b"late attachment", "text/plain")
    local.put(wire.Status(123, "runner", vocab.STOP).encode(), attachment=wire.seq_attachment(1000))
    assert rec.wait_idle(0.3, 5.0)
    summary = rec.close()
    assert rec.close() is summary  # idempotent
    with pytest.raises(RuntimeError):
        rec.add_metadata("too late", {})

    want = expected(range(STEPS))
    n_status = sum(1 for ch, _ in want if ch == wire.STATUS)
    assert summary.counts == {wire.STATE: STEPS, wire.COMMAND: STEPS, wire.REFERENCE: STEPS,
                              wire.EVENT: STEPS // 10, wire.STATUS: n_status + 1}
    assert summary.skipped == {f"{ns}/{helpers.UNKNOWN}": STEPS // 50}
    assert summary.no_seq == 0 and summary.late == 0

    # standard ROS 2 decoding of the file, and the bytes are the wire bytes
    got = messages_in(path)
    (runner_status,) = got.pop((wire.STATUS, 1000))
    assert runner_status[2].node == "runner" and runner_status[1].publish_time == 123
    assert set(got) == set(want)
    for key, entries in got.items():
        assert len(entries) == 1, f"{key} recorded {len(entries)} times"
        channel, message, decoded = entries[0]
        assert channel.topic == f"/{ns}/{key[0]}"
        assert channel.message_encoding == "cdr"
        assert message.data == want[key]
        assert message.publish_time == header_stamp_ns(want[key])
        assert t_before <= message.log_time <= time.time_ns()
        if key[0] == wire.STATE:
            ref = wire.JointState.decode(want[key])
            np.testing.assert_array_equal(decoded.position, ref.position)
            assert tuple(decoded.name) == helpers.NAMES
        if key[0] == wire.COMMAND:
            assert decoded.state_seq == key[1]

    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        schemas = {s.name: s for s in reader.get_summary().schemas.values()}
        assert set(schemas) == {wire.CHANNEL_TYPES[c].SCHEMA for c in (wire.STATE, wire.COMMAND, wire.REFERENCE, wire.EVENT, wire.STATUS)}
        assert all(s.encoding == "ros2msg" and s.data.decode() == wire.SCHEMAS[s.name] for s in schemas.values())

    log = read_log(path)
    assert log.namespace == ns and log.profile == "ros2"
    np.testing.assert_array_equal(log.states.seq, np.arange(STEPS))
    np.testing.assert_array_equal(log.states.stamp_ns, 1_000_000_000 + np.arange(STEPS) * helpers.PERIOD_NS)
    assert log.states.q.shape == (STEPS, helpers.NQ)
    np.testing.assert_array_equal(log.states.q[17], wire.JointState.decode(want[(wire.STATE, 17)]).position)
    np.testing.assert_array_equal(log.commands.state_seq, np.arange(STEPS))
    assert log.references.ee.shape == (STEPS, 3)
    assert len(log.estimates) == 0 and log.estimates.disturbance.shape == (0, 0)
    assert [e.detail for _, _, e in log.events][:2] == ["step 0", "step 10"]
    assert len(log.statuses) == n_status + 1
    assert log.metadata["run"] == {"scenario": "recorder-test", "seed": "7"}
    assert log.metadata["metrics"] == {"ee_rmse_m": "0.001"}
    assert log.metadata["recorder"]["skipped_keys"] == f"{ns}/{helpers.UNKNOWN}={STEPS // 50}"
    assert log.attachments == {"scenario.yaml": b"name: recorder-test\n", "notes.txt": b"late attachment"}
    assert {c.channel: c.count for c in log.channels}[wire.STATE] == STEPS
    assert log.start_ns >= t_before and log.end_ns >= log.start_ns

    text = describe(path).text
    assert f"/{ns}/state" in text and "recorder-test" in text and "ee_rmse_m=0.001" in text
    assert len(text.splitlines()) < 40


def test_chunks_close_on_time_while_recording(tmp_path: Path, hub) -> None:
    """Data reaches the OS within the chunk interval, not only when a chunk fills or at close."""
    port, session = hub
    path = tmp_path / "live.mcap"
    rec = Recorder(path, session, "test/live", chunk_interval_s=0.2).start()
    pub = session.declare_publisher("test/live/state")
    size0 = path.stat().st_size
    for k in range(20):
        pub.put(helpers.messages_for_step(k)[0][2], attachment=wire.seq_attachment(k))
    time.sleep(0.6)
    grown = path.stat().st_size
    summary = rec.close()
    assert grown > size0 + 100  # a chunk was written while the recorder was still open
    assert summary.counts == {wire.STATE: 20} and summary.flushes >= 1


def test_killed_recorder_loses_at_most_the_last_half_second(tmp_path: Path) -> None:
    port = free_port()
    ns = "test/kill"
    path = tmp_path / "killed.mcap"
    sent_file = tmp_path / "sent.json"
    recorder = subprocess.Popen([sys.executable, str(HELPER), "record", "--port", str(port), "--ns", ns, "--out", str(path)],
                                env=ENV, stdout=subprocess.PIPE, text=True)
    try:
        assert recorder.stdout.readline().strip() == "ready"
        pub = publish(port, ns, "--rate", "200", "--duration", "3.0", "--sent", str(sent_file))
        # kill once the publisher has been sending for a while (it starts after discovery)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and (not path.exists() or path.stat().st_size < 20_000):
            time.sleep(0.05)
        time.sleep(1.6)
        kill_ns = time.time_ns()
        recorder.send_signal(signal.SIGKILL)
        recorder.wait(10)
        assert pub.wait(60) == 0
    finally:
        if recorder.poll() is None:
            recorder.kill()
    sent = json.loads(sent_file.read_text())
    assert min(t for _, _, t in sent) < kill_ns - 1.5e9, "the publisher did not run long enough before the kill"

    with pytest.raises(LogError, match="hil recover"):
        read_log(path)
    with open(path, "rb") as f, pytest.raises(Exception):
        list(make_reader(f).iter_messages())
    assert "damaged" in describe(path).text and "truncated" in describe(path).damage

    fixed = tmp_path / "fixed.mcap"
    rs = recover(path, fixed)
    assert not rs.complete and rs.messages > 0 and rs.metadata >= 1 and rs.attachments == 1
    log = read_log(fixed)  # a valid file now
    assert log.metadata["run"] == {"scenario": "killed"}
    assert log.attachments == {"note.txt": b"recorded by a process that will be killed"}

    got = messages_in(fixed)
    steps = max(seq for ch, seq, _ in sent if ch == wire.STATE) + 1
    want = expected(range(steps))
    for key, entries in got.items():
        assert len(entries) == 1 and entries[0][1].data == want[key]
    must_have = {(ch, seq) for ch, seq, t in sent if ch != helpers.UNKNOWN and t < kill_ns - 0.5e9 - 0.3e9}
    missing = must_have - set(got)
    assert not missing, f"{len(missing)} messages sent more than 0.8 s before the kill are missing, e.g. {sorted(missing)[:5]}"
    assert all(t < kill_ns + 0.1e9 for ch, seq, t in sent if (ch, seq) in got)


def _small_log(tmp_path: Path, hub) -> Path:
    port, session = hub
    path = tmp_path / "small.mcap"
    rec = Recorder(path, session, "test/cut", metadata={"run": {"scenario": "cut"}}, chunk_interval_s=0.05).start()
    pubs = {ch: session.declare_publisher(f"test/cut/{ch}") for ch in wire.CHANNELS}
    for k in range(60):
        for ch, seq, data in helpers.messages_for_step(k):
            if ch in pubs:
                pubs[ch].put(data, attachment=wire.seq_attachment(seq))
        if k % 20 == 19:
            time.sleep(0.15)  # several chunks
    rec.wait_idle(0.2)
    rec.close()
    return path


def test_recover_cut_files_keeps_every_complete_message(tmp_path: Path, hub) -> None:
    path = _small_log(tmp_path, hub)
    data = path.read_bytes()
    full = messages_in(path)
    want = expected(range(60))
    # a complete file recovers losslessly
    rs = recover(path, tmp_path / "same.mcap")
    assert rs.complete and rs.bytes_lost == 0 and rs.messages == sum(len(v) for v in full.values())
    assert set(messages_in(tmp_path / "same.mcap")) == set(full)
    previous = -1
    for frac in (0.3, 0.5, 0.7, 0.9, 0.97):
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(data[: int(len(data) * frac)])
        with pytest.raises(LogError):
            read_log(cut)
        rs = recover(cut, tmp_path / f"fixed{frac}.mcap")
        assert not rs.complete and rs.bytes_read + rs.bytes_lost == int(len(data) * frac)
        got = messages_in(tmp_path / f"fixed{frac}.mcap")
        for key, entries in got.items():
            assert len(entries) == 1 and entries[0][1].data == want[key]
        assert len(got) >= previous  # a longer prefix never holds fewer messages
        previous = len(got)
        assert "kept:" in str(rs)
    assert previous > 0


def test_not_an_mcap_file(tmp_path: Path) -> None:
    bad = tmp_path / "notes.mcap"
    bad.write_text("hello, this is not a log\n")
    with pytest.raises(LogError, match="not an MCAP file"):
        read_log(bad)
    with pytest.raises(LogError, match="no such file"):
        read_log(tmp_path / "missing.mcap")
    with pytest.raises(ValueError, match="not an MCAP file"):
        recover(bad, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()


@settings(max_examples=200, deadline=None)
@given(stamp=st.integers(0, 2**32 * 1_000_000_000 - 1), channel=st.sampled_from([wire.STATE, wire.COMMAND, wire.EVENT, wire.STATUS]))
def test_header_stamp_is_read_without_decoding(stamp: int, channel: str) -> None:
    msg = {
        wire.STATE: lambda: wire.JointState(stamp, ("a",), np.zeros(1), np.zeros(1), np.zeros(1)),
        wire.COMMAND: lambda: wire.TorqueCommand(stamp, 3, np.ones(2)),
        wire.EVENT: lambda: wire.Event(stamp, "plant", "kind", "warn", "x"),
        wire.STATUS: lambda: wire.Status(stamp, "plant", vocab.RUNNING, 1, 2, 3),
    }[channel]()
    assert header_stamp_ns(msg.encode()) == stamp == wire.decode(channel, msg.encode()).stamp_ns
