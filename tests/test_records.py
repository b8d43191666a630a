"""Records in batches (lockstep): the batch format, the recorder's judgement of each record, and a lockstep
run whose log holds every record once although its states crossed the wire only to the controller."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from harness.contract import auth, wire
from harness.contract import vocabulary as vocab
from harness.contract.errors import WireError
from harness.log.reader import read_log
from harness.log.recorder import Recorder
from harness.run.runner import run_scenario
from harness.transport.session import free_port, open_session

ROOT = Path(__file__).resolve().parent.parent
NS = "hil/run_records"


def _record(channel: str, seq: int, payload: bytes) -> tuple[str, bytes, bytes]:
    return channel, payload, wire.seq_attachment(seq)


def _state(k: int) -> bytes:
    return wire.JointState(1_000 + k, ("j1", "j2"), np.array([k, 0.5]), np.zeros(2), np.ones(2)).encode()


def test_a_batch_unpacks_to_the_records_packed_and_refuses_what_is_not_one():
    records = [("state", b"\x00\x01payload", b"a" * 24), ("estimate", b"", b""), ("status", b"x" * 300, b"b" * 8)]
    data = wire.pack_records(records)
    assert wire.unpack_records(data) == records
    assert wire.unpack_records(wire.pack_records([])) == []
    for bad, why in [(data[:-1], "runs past the end"), (data + b"\x00", "after the last record"),
                     (wire.pack_records([("records", b"", b"")]), "names no channel"),
                     (wire.pack_records([("bogus", b"", b"")]), "names no channel"), (b"\x01", "records")]:
        with pytest.raises(WireError, match=why):
            wire.unpack_records(bad)


def test_the_recorder_takes_a_batch_on_its_one_mac_and_counts_its_refused_records(tmp_path):
    """... and its tap (what a live view is fed) is handed each record it writes, and nothing else."""
    key, stranger = auth.new_key(), auth.new_key()
    port = free_port()
    hub = open_session(port, hub=True)
    tapped = []
    rec = Recorder(tmp_path / "run.mcap", hub, NS, key=key, heard_live=wire.LOCKSTEP_HEARD_LIVE,
                   tap=lambda *m: tapped.append(m)).start()
    peer = open_session(port)
    try:
        time.sleep(0.5)  # the recorder's subscriptions reach the peer
        batches = peer.declare_publisher(wire.key(NS, wire.RECORDS))
        live_state = peer.declare_publisher(wire.key(NS, wire.STATE))

        def put_batch(records, seq, signer=key):
            payload = wire.pack_records(records)
            batches.put(payload, attachment=auth.signed_attachment(signer, wire.key(NS, wire.RECORDS), seq, payload))

        # state 1 is a sample the sender refused as not authentic: an empty record, counted, not data
        put_batch([_record("state", 0, _state(0)), ("state", b"", b""), _record("state", 2, _state(2))], 0)
        put_batch([_record("state", 3, _state(3))], 1, signer=stranger)  # a forged batch: dropped whole
        batches.put(b"\x05\x00", attachment=auth.signed_attachment(key, wire.key(NS, wire.RECORDS), 2, b"\x05\x00"))
        live_state.put(_state(4), attachment=auth.signed_attachment(key, wire.key(NS, wire.STATE), 4, _state(4)))
        time.sleep(0.5)
    finally:
        peer.close()
        rec.close()
        hub.close()
    log = read_log(tmp_path / "run.mcap")
    assert log.states.seq.tolist() == [0, 2]  # the refused record and the forged batch are not data
    assert log.states.q[:, 0].tolist() == [0.0, 2.0]  # the records' own bytes
    meta = log.metadata["recorder"]
    assert int(meta["samples_unauthenticated"]) == 2  # one refused record, one forged batch
    assert meta["unauthenticated_keys"] == f"{NS}/records=1,{NS}/state=1"
    assert int(meta["samples_skipped"]) == 1  # the malformed batch
    assert int(meta["record_batches"]) == 1
    assert [(c, p, s) for c, p, s, _t in tapped] == [("state", _state(0), 0), ("state", _state(2), 2)]
    assert [t for *_m, t in tapped] == log.states.log_time_ns.tolist()
    # a state put live is not heard: in lockstep the plant's states reach the log through its batches only


def test_a_lockstep_run_logs_every_record_once_from_batches(tmp_path):
    r = run_scenario(ROOT / "scenarios/default.yaml", out=tmp_path, clock="lockstep")
    log = read_log(r.log_path)
    n = r.scenario.n_steps
    assert int(log.metadata["recorder"]["record_batches"]) > 0
    assert log.states.seq.tolist() == list(range(n))  # each state once, none lost at the end
    assert sorted(log.references.seq.tolist()) == list(range(n))
    assert len(log.estimates) == n and sorted(log.commands.state_seq.tolist()) == list(range(n))
    applied = [st for _t, _s, st in log.statuses if st.node == vocab.PLANT and st.state == vocab.RUNNING]
    assert [st.applied_state_seq for st in applied] == list(range(n))
    assert int(log.metadata["recorder"]["samples_unauthenticated"]) == 0
    assert r.passed
