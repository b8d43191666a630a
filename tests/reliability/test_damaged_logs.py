"""Damaged logs against every log tool: each says what is wrong, none prints a traceback, and the tools that
read messages agree that a log with a bad chunk is not data."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from conftest import ROOT
from harness.run.runner import run_scenario

HIL = [sys.executable, "-m", "harness.cli.main"]


@pytest.fixture(scope="module")
def good_log(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("damaged")
    data = {**yaml.safe_load((ROOT / "scenarios" / "computed_torque.yaml").read_text()), "duration_s": 2.0}
    sc = tmp / "s.yaml"
    sc.write_text(yaml.safe_dump(data))
    r = run_scenario(sc, out=tmp / "runs")
    assert r.passed
    return r.log_path


def _chunk_offsets(path: Path) -> list[int]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [c.chunk_start_offset for c in make_reader(f).get_summary().chunk_indexes]


def _summary(path: Path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return make_reader(f).get_summary()


def _damaged(good: Path, tmp: Path, how: str) -> Path:
    data = bytearray(good.read_bytes())
    s = _summary(good)
    if how == "chunk":  # one byte inside the compressed data of a chunk in the middle
        start = _chunk_offsets(good)[len(_chunk_offsets(good)) // 2]
        data[start + 200] ^= 0xFF
    elif how == "truncated":
        data = data[: len(data) * 2 // 3]
    elif how == "footer":  # the summary's start in the footer
        data[-25] ^= 0xFF
    elif how == "summary offset":  # the footer's summary offset start
        data[-17] ^= 0xFF
    elif how == "seal length":  # the length field of the seal's metadata record
        data[next(m.offset for m in s.metadata_indexes if m.name == "seal") + 1] ^= 0x01
    elif how == "chunk length":  # the length field of a chunk in the middle
        data[_chunk_offsets(good)[len(_chunk_offsets(good)) // 2] + 1] ^= 0x01
    elif how == "reference attachment":  # inside reference.npz: its zip directory
        att = next(a for a in s.attachment_indexes if a.name == "reference.npz")
        data[att.offset + att.length - 30] ^= 0xFF
    out = tmp / f"{how.replace(' ', '_')}.mcap"
    out.write_bytes(bytes(data))
    return out


DAMAGES = ["chunk", "truncated", "footer", "summary offset", "seal length", "chunk length", "reference attachment"]


def _flat(text: str) -> str:
    return " ".join(text.split())


@pytest.mark.parametrize("how", DAMAGES)
def test_every_tool_diagnoses_a_damaged_log_the_same_way_without_a_traceback(good_log, tmp_path, how):
    from harness.log.integrity import diagnose

    bad = _damaged(good_log, tmp_path, how)
    assert diagnose(good_log) is None
    damage = diagnose(bad)
    assert damage, f"{how}: not found"
    results = {}
    for tool in (["info"], ["check"], ["replay", "--wait", "0", "--speed", "0"], ["audit"],
                 ["recover", str(bad), str(tmp_path / "fixed.mcap")]):
        args = [*HIL, *tool] if tool[0] == "recover" else [*HIL, *tool, str(bad)]
        r = subprocess.run(args, capture_output=True, text=True, timeout=120)
        assert "Traceback" not in r.stderr, f"{tool}: {r.stderr}"
        results[tool[0]] = r
        assert _flat(damage) in _flat(r.stdout + r.stderr), f"{tool[0]} does not say {damage!r}: {r.stdout} {r.stderr}"
    for tool in ("info", "check", "replay"):  # they read messages: a damaged log is an unusable one
        assert results[tool].returncode == 2, f"{tool}: {results[tool].stdout} {results[tool].stderr}"
        said = results[tool].stderr + results[tool].stdout
        assert "hil recover" in said, f"{tool} gives no way out: {said}"
    assert "WARNING" in results["info"].stdout  # and it shows what can still be read
    audit = results["audit"]
    assert audit.returncode == 1 and "AUDIT FAIL" in audit.stdout  # it salvages and says what still holds
    assert results["recover"].returncode == 0, results["recover"].stderr
    assert diagnose(tmp_path / "fixed.mcap") is None  # what recover writes is sound


def _without_seal(good: Path, dst: Path, seal: dict[str, str] | None) -> Path:
    """``good`` rewritten without its seal record (``seal`` None) or with ``seal`` in its place."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(good, "rb") as fin, open(dst, "wb") as fout:
        reader = make_reader(fin)
        w = Writer(fout)
        w.start(profile=reader.get_header().profile, library="tests")
        for m in reader.iter_metadata():
            if m.name != "seal":
                w.add_metadata(m.name, dict(m.metadata))
            elif seal is not None:
                w.add_metadata("seal", seal)
        for a in reader.iter_attachments():
            w.add_attachment(create_time=a.create_time, log_time=a.log_time, name=a.name, media_type=a.media_type,
                             data=a.data)
        summary = reader.get_summary()
        sids = {i: w.register_schema(x.name, x.encoding, x.data) for i, x in summary.schemas.items()}
        cids = {i: w.register_channel(c.topic, c.message_encoding, sids[c.schema_id], dict(c.metadata))
                for i, c in summary.channels.items()}
        for _s, _c, m in reader.iter_messages(log_time_order=False):
            w.add_message(cids[m.channel_id], log_time=m.log_time, data=m.data, publish_time=m.publish_time,
                          sequence=m.sequence)
        w.finish()
    return dst


@pytest.mark.parametrize("seal", [None, {}, {"version": "1", "outcome": "finished"}, {"version": "1", "count:/x": "many",
                                                                                        "digest:/x": "00"}],
                         ids=["missing", "empty", "no digests", "unreadable count"])
def test_a_log_without_a_readable_seal_never_passes_audit(good_log, tmp_path, seal):
    bad = _without_seal(good_log, tmp_path / "unsealed.mcap", seal)
    r = subprocess.run([*HIL, "audit", str(bad)], capture_output=True, text=True, timeout=120)
    assert "Traceback" not in r.stderr, r.stderr
    assert r.returncode == 1 and "AUDIT FAIL" in r.stdout, r.stdout
    assert "FAIL  messages" in r.stdout, r.stdout


def test_a_closed_pipe_is_not_a_traceback(good_log):
    r = subprocess.run(f"{sys.executable} -m harness.cli.main info {good_log} | head -1", shell=True, capture_output=True,
                       text=True, timeout=60)
    assert "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr, r.stderr
    assert r.stdout.strip()


@pytest.mark.parametrize("where", ["chunk header", "metadata content", "metadata length"])
def test_recover_keeps_every_intact_chunk_after_a_damaged_record(good_log, tmp_path, where):
    from mcap.reader import make_reader

    from harness.log.recover import recover

    with open(good_log, "rb") as f:
        s = make_reader(f).get_summary()
    total = sum(s.statistics.channel_message_counts.values())
    chunks = sorted(c.chunk_start_offset for c in s.chunk_indexes)
    meta = sorted(m.offset for m in s.metadata_indexes)
    at = {"chunk header": chunks[len(chunks) // 2] + 3, "metadata content": meta[-1] + 20,
          "metadata length": meta[0] + 3}[where]
    data = bytearray(good_log.read_bytes())
    data[at] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    rs = recover(bad, tmp_path / "fixed.mcap")
    per_chunk = total / len(chunks)
    if where == "chunk header":  # that chunk's messages are gone, every later chunk's are not
        assert total - 1.5 * per_chunk <= rs.messages < total
    else:  # damaged metadata costs no messages (on main: 0 kept)
        assert rs.messages == total
    assert rs.attachments == 2 and rs.metadata >= 5


def test_a_damaged_chunk_that_introduced_a_channel_costs_only_its_own_messages(good_log, tmp_path):
    """The recorder writes a channel's record into the chunk where the channel first appears. With that chunk
    damaged but the summary intact, recover takes the channels from the summary: every later message of the
    channel is kept (without it, all of them were orphans)."""
    from mcap.data_stream import ReadDataStream
    from mcap.reader import make_reader
    from mcap.records import Channel, Chunk, Message
    from mcap.stream_reader import breakup_chunk

    from harness.log.recover import recover

    with open(good_log, "rb") as f:
        s = make_reader(f).get_summary()
        victim, victim_messages = None, 0
        for c in sorted(s.chunk_indexes, key=lambda c: c.chunk_start_offset)[1:]:  # not the first chunk
            f.seek(c.chunk_start_offset + 9)
            inner = breakup_chunk(Chunk.read(ReadDataStream(f)))
            if any(isinstance(x, Channel) for x in inner):
                # its last byte is compressed data (a chunk ends with its records): its CRC fails, its framing holds
                victim = c.chunk_start_offset + c.chunk_length - 1
                victim_messages = sum(isinstance(x, Message) for x in inner)
                break
    assert victim is not None, "no chunk after the first introduces a channel: the test needs one"
    data = bytearray(good_log.read_bytes())
    data[victim] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    rs = recover(bad, tmp_path / "fixed.mcap")
    assert rs.chunks_corrupt == 1 and rs.orphan_messages == 0
    assert rs.messages == sum(s.statistics.channel_message_counts.values()) - victim_messages


def test_replay_on_a_port_in_use_is_a_clear_error(good_log):
    from harness.transport.session import free_port, open_session

    port = free_port()
    live = open_session(port, hub=True)  # e.g. a live run's runner
    try:
        r = subprocess.run([*HIL, "replay", str(good_log), "--port", str(port), "--wait", "0"], capture_output=True,
                           text=True, timeout=60)
    finally:
        live.close()
    assert r.returncode == 2 and "Traceback" not in r.stderr and f"cannot listen on tcp/127.0.0.1:{port}" in r.stderr


def test_audit_of_a_flipped_byte_in_an_attachment_is_a_finding_not_a_crash(good_log, tmp_path):
    from mcap.reader import make_reader

    with open(good_log, "rb") as f:
        att = next(a for a in make_reader(f).get_summary().attachment_indexes if a.name == "scenario.yaml")
    data = bytearray(good_log.read_bytes())
    data[att.offset + att.length - 30] ^= 0x80  # inside the scenario text: invalid UTF-8 or a changed character
    bad = tmp_path / "att.mcap"
    bad.write_bytes(bytes(data))
    r = subprocess.run([*HIL, "audit", str(bad)], capture_output=True, text=True, timeout=120)
    assert "Traceback" not in r.stderr, r.stderr
    assert r.returncode == 1 and "AUDIT FAIL" in r.stdout
