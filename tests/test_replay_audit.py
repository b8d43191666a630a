"""Replay, audit and log checks on a real run's log (real processes, real Zenoh, real MCAP)."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import SeekingReader, make_reader

from controller.process import recompute_commands
from harness.contract import wire
from harness.evaluate.audit import audit_log
from harness.evaluate.checks import Rules, assert_log_ok, check_log, settle_time
from harness.log.reader import read_log
from harness.log.seal import copy_log
from harness.run.runner import run_scenario
from harness.transport.session import free_port, open_session

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def run_log(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("run")
    data = yaml.safe_load((ROOT / "scenarios/computed_torque.yaml").read_text())
    data.update(name="audited", duration_s=1.5, jitter={"state_latency": {"constant_ms": 1, "random_ms": 2},
                                                        "state_drop_probability": 0.05})
    sc = tmp / "audited.yaml"
    sc.write_text(yaml.safe_dump(data))
    r = run_scenario(sc, out=tmp)
    assert r.passed, [c.message for c in r.checks if not c.passed] + r.problems
    return r.log_path


def _messages(path: Path) -> list[tuple[str, int, int, bytes]]:
    with open(path, "rb") as f:
        return [(c.topic.rsplit("/", 1)[-1], m.sequence, m.log_time, bytes(m.data))
                for _s, c, m in make_reader(f).iter_messages(log_time_order=True)]


def test_a_read_gives_each_channel_in_log_time_order_and_the_seals_digests(run_log):
    """read_log walks the file once, in file order: each channel's messages still come in log-time order (as
    the MCAP reader's log-time iteration gives them), and the digests it takes on the way are those a seal
    records (scoring seals with them instead of reading the file once more)."""
    from harness.log.seal import message_digests

    log = read_log(run_log)
    in_time = _messages(run_log)
    for channel, series in (("state", log.states), ("command", log.commands), ("reference", log.references)):
        want = [(seq, t) for ch, seq, t, _ in in_time if ch == channel]
        assert len(want) > 100
        assert list(zip(series.seq.tolist(), series.log_time_ns.tolist())) == want, channel
    assert len(log.statuses) == sum(ch == "status" for ch, *_ in in_time) > 0
    assert log.digests.counts and log.digests.record() == message_digests(run_log).record()


def test_sealing_keeps_the_recorders_chunks_byte_for_byte_with_the_seal_in_front(run_log, tmp_path):
    """A seal is written ahead of the messages and moves none of them: every chunk of the sealed log is the
    unsealed one's, byte for byte and in order, both of mcap's readers check every CRC of it, and a log sealed
    again holds only the new seal."""
    from mcap.records import Chunk, Metadata
    from mcap.stream_reader import StreamReader

    from harness.log.seal import seal_log

    def records(path: Path) -> list:
        with open(path, "rb") as f:
            return list(StreamReader(f, emit_chunks=True, validate_crcs=True).records)

    resealed = tmp_path / "resealed.mcap"
    resealed.write_bytes(run_log.read_bytes())
    seal_log(resealed, {"ee_rmse_m": 0.001}, "finished")
    before, after = records(run_log), records(resealed)
    chunks = [r for r in after if isinstance(r, Chunk)]
    assert len(chunks) >= 3 and chunks == [r for r in before if isinstance(r, Chunk)]
    first_chunk = next(i for i, r in enumerate(after) if isinstance(r, Chunk))
    seals = [i for i, r in enumerate(after) if isinstance(r, Metadata) and r.name == "seal"]
    assert len(seals) == 1 and seals[0] < first_chunk
    assert _messages(resealed) == _messages(run_log)
    with open(resealed, "rb") as f:
        summary = SeekingReader(f, validate_crcs=True).get_summary()
    assert summary.statistics.metadata_count == len(summary.metadata_indexes) == sum(
        isinstance(r, Metadata) for r in after)
    log = read_log(resealed)
    assert log.metadata["metrics"] == {"ee_rmse_m": "0.001"} and log.metadata["seal"]["outcome"] == "finished"
    assert audit_log(resealed).item("messages").verdict == "pass"


# ------------------------------------------------------------------ audit


def test_audit_passes_on_a_fresh_log(run_log):
    rep = audit_log(run_log, recompute=recompute_commands)
    assert rep.passed, str(rep)
    assert {i.name for i in rep.items if i.verdict == "pass"} >= {
        "file", "messages", "attachment scenario.yaml", "attachment reference.npz", "scenario", "reference", "commands", "metrics"}
    assert "bit for bit" in rep.item("commands").detail


def test_audit_fails_on_a_flipped_byte_in_a_command(run_log, tmp_path):
    target = 40

    def flip(topic: str, i: int, data: bytes) -> bytes:
        if topic.endswith("/command") and i == target:
            b = bytearray(data)
            b[-2] ^= 0x04  # inside the last effort float
            return bytes(b)
        return data

    forged = tmp_path / "forged.mcap"
    copy_log(run_log, forged, transform=flip)  # a well-formed file: only the audit's recompute and the seal can tell
    rep = audit_log(forged, recompute=recompute_commands)
    assert not rep.passed
    assert rep.item("commands").verdict == "fail" and "1 of" in rep.item("commands").detail
    cmd_seq = read_log(run_log).commands.seq[target]
    assert f"command seq {cmd_seq} " in rep.item("commands").detail
    assert rep.item("messages").verdict == "fail" and "/command" in rep.item("messages").detail
    assert rep.item("file").verdict == "pass" and rep.item("attachment scenario.yaml").verdict == "pass"


def test_audit_fails_on_a_flipped_byte_in_the_file_and_says_what_survives(run_log, tmp_path):
    raw = bytearray(run_log.read_bytes())
    with open(run_log, "rb") as f:
        chunks = SeekingReader(f).get_summary().chunk_indexes
    assert len(chunks) >= 3
    mid = chunks[len(chunks) // 2]
    raw[mid.chunk_start_offset + mid.chunk_length // 2] ^= 0xFF  # inside one chunk's compressed messages
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(raw)
    rep = audit_log(bad, recompute=recompute_commands)
    assert not rep.passed and rep.item("file").verdict == "fail" and "CRC" in rep.item("file").detail
    assert rep.item("messages").verdict == "fail"  # fewer messages than sealed
    assert rep.item("commands").verdict == "pass", str(rep)  # the other chunks' commands still recompute bit for bit
    assert rep.item("attachment scenario.yaml").verdict == "pass"


def test_audit_of_a_truncated_log_verifies_what_is_left(run_log, tmp_path):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(run_log.read_bytes()[: int(run_log.stat().st_size * 0.7)])
    rep = audit_log(cut, recompute=recompute_commands)
    assert not rep.passed
    assert "truncated" in rep.item("file").detail
    assert rep.item("attachment scenario.yaml").verdict == "pass"  # written before the messages: still checkable
    assert rep.item("commands").verdict == "pass"  # the commands that survive still recompute bit for bit
    assert rep.item("messages").verdict == "fail"  # fewer than sealed
    assert "could not verify" in str(rep) or "failed:" in str(rep)


def test_audit_fails_on_every_swapped_attachment(run_log, tmp_path):
    names = sorted(read_log(run_log).attachments)
    assert {"scenario.yaml", "reference.npz"} <= set(names)  # model files join this list when runs attach them
    for name in names:
        original = read_log(run_log).attachments[name]
        swapped = tmp_path / f"swapped-{name}.mcap"
        copy_log(run_log, swapped, replace_attachments={name: original + b"\n# swapped\n"})
        rep = audit_log(swapped, recompute=recompute_commands)
        assert not rep.passed, name
        assert rep.item(f"attachment {name}").verdict == "fail", str(rep)
        assert all(i.verdict != "fail" for i in rep.items if i.name.startswith("attachment ") and i.name != f"attachment {name}")


# ------------------------------------------------------------------ replay


def test_replayed_log_reaches_a_subscriber_message_for_message(run_log, tmp_path):
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "harness.cli.main", "replay", str(run_log), "--port", str(port), "--speed", "1",
                             "--wait", "30"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()  # "replaying ... waiting for subscribers": listening now
        assert "replaying" in line, line + proc.stderr.read()
        ns = read_log(run_log).namespace
        got: list[tuple[str, int, bytes, int]] = []
        lock = threading.Lock()

        def on(sample) -> None:
            att = sample.attachment.to_bytes() if sample.attachment is not None else None
            with lock:
                got.append((str(sample.key_expr).rsplit("/", 1)[-1], wire.seq_from_attachment(att),
                            sample.payload.to_bytes(), time.monotonic_ns()))

        s = open_session(port)
        sub = s.declare_subscriber(f"{ns}/**", on)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        time.sleep(0.3)
        sub.undeclare()
        s.close()
    finally:
        if proc.poll() is None:
            proc.kill()
    # everything but the runner's start and stop, which would be commands to a live run
    want = [m for m in _messages(run_log) if not (m[0] == wire.STATUS and wire.Status.decode(m[3]).node == "runner")]
    assert len(want) < len(_messages(run_log))
    assert len(got) == len(want), out
    for ch in {w[0] for w in want}:
        w = [(seq, data) for c, seq, _t, data in want if c == ch]
        g = [(seq, data) for c, seq, data, _t in got if c == ch]
        assert g == w, f"{ch}: replayed samples differ"
    # timing: receive-time deltas against the log's log_time deltas
    t_log = np.array([t for _c, _s, t, _d in want], dtype=np.int64)
    t_rx = np.array([t for *_x, t in got], dtype=np.int64)
    err_ms = np.abs((t_rx - t_rx[0]) - (t_log - t_log[0])) / 1e6
    print(f"replay timing error: p50 {np.percentile(err_ms, 50):.3f} ms, p99 {np.percentile(err_ms, 99):.3f} ms, "
          f"max {err_ms.max():.3f} ms over {len(got)} messages")
    assert np.percentile(err_ms, 99) < 25.0


# ------------------------------------------------------------------ log checks


def test_log_checks_pass_on_a_good_run_and_skip_what_the_log_cannot_show(run_log):
    results = {r.name: r for r in assert_log_ok(run_log)}
    assert results["torque_rate"].verdict == "skip"  # serial arms have no torque-rate limit
    assert results["observer_settling"].verdict == "skip" and "no disturbance estimates" in results["observer_settling"].detail
    assert results["sequence"].verdict == "pass"


def test_log_checks_name_the_first_bad_command_and_its_time(run_log, tmp_path):
    log = read_log(run_log)
    bad_i = 60

    def overdrive(topic: str, i: int, data: bytes) -> bytes:
        if topic.endswith("/command") and i >= bad_i:
            c = wire.TorqueCommand.decode(data)
            c.effort = c.effort.copy()
            c.effort[1] = 80.0 if i == bad_i else c.effort[1]
            if i == bad_i + 5:
                c.effort[0] = float("nan")
            return c.encode()
        return data

    forged = tmp_path / "overdriven.mcap"
    copy_log(run_log, forged, transform=overdrive)
    res = {r.name: r for r in check_log(read_log(forged), Rules(tau_rate_max_nm_s=2000.0))}
    t0 = log.states.stamp_ns.min()
    lim = res["torque_limits"]
    assert lim.verdict == "fail" and f"command seq {log.commands.seq[bad_i]}" == lim.where
    assert lim.at_s == pytest.approx((log.commands.stamp_ns[bad_i] - t0) / 1e9)
    assert lim.value == np.inf and lim.limit == 1.0  # the NaN command five later counts as over every limit
    assert res["commands_finite"].verdict == "fail" and res["commands_finite"].where.startswith(f"command seq {log.commands.seq[bad_i + 5]}")
    assert res["torque_rate"].verdict == "fail"
    assert res["joint_limits"].verdict == "pass"  # the states were not touched

    cli = subprocess.run([sys.executable, "-m", "harness.cli.main", "check", str(forged)], capture_output=True, text=True, timeout=60)
    assert cli.returncode == 1 and "FAIL  torque_limits" in cli.stdout and "first at t=" in cli.stdout
    ok = subprocess.run([sys.executable, "-m", "harness.cli.main", "check", str(run_log)], capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0, ok.stdout


def test_tight_rules_fail_latency_and_rmse(run_log, tmp_path):
    rules = tmp_path / "rules.yaml"
    rules.write_text("latency_deadline_ms: 0.5\nee_rmse_max_m: 1.0e-9\n")
    cli = subprocess.run([sys.executable, "-m", "harness.cli.main", "check", str(run_log), "--rules", str(rules)],
                         capture_output=True, text=True, timeout=60)
    assert cli.returncode == 1
    assert "FAIL  latency" in cli.stdout and "FAIL  ee_rmse" in cli.stdout
    rules.write_text("latency_deadline: 3\n")
    bad = subprocess.run([sys.executable, "-m", "harness.cli.main", "check", str(run_log), "--rules", str(rules)],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "latency_deadline" in bad.stderr


def test_settle_time_of_an_estimate():
    t = np.arange(0, 3, 0.01)
    d = np.where(t < 0.5, 0.0, 10.0 * (1 - np.exp(-(t - 0.5) / 0.1)))[:, None]  # first order, tau = 0.1 s
    s, final = settle_time(t, d, tol_rel=0.1, tol_abs=0.1)
    assert final[0] == pytest.approx(10.0, abs=1e-3)
    assert s == pytest.approx(0.5 + 0.1 * np.log(10), abs=0.02)  # within 10 % after 2.3 tau
    noisy = d + np.where(t > 2.9, 5.0, 0.0)[:, None]
    assert settle_time(t, noisy, 0.1, 0.1)[0] is None  # still moving at the end: never settles
