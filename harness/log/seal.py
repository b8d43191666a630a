"""Sealing a finished run log: the metrics and message digests go into the MCAP itself.

Why a rewrite: the metrics are computed from the complete log (``read_log``
needs the footer and summary), so they exist only after the recorder closed
the file. MCAP has no in-place append after the footer, so ``seal_log`` copies
the file once, record for record, into a new MCAP (same header profile, the
original metadata and attachments first, then every message with its
log_time, publish_time, sequence and bytes unchanged, in file order), adds
the ``metrics`` and ``seal`` metadata records (ahead of the messages, so a
copy cut short later keeps them) and atomically replaces the original. Message bytes are never re-encoded; only the chunking changes.

``seal`` holds, per channel, the message count and a SHA-256 over each
message's (sequence, log_time, publish_time, data) in file order, so ``hil
audit`` can tell that no message was changed, dropped or added since the run.
``copy_log`` is the same copy with an optional per-message transform (tests
use it to forge a tampered but well-formed log).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import os
import struct
from pathlib import Path
from typing import Callable

from mcap.reader import SeekingReader
from mcap.writer import CompressionType, Writer

from harness.log import signing

SEAL_VERSION = "1"
_REC = struct.Struct("<IQQI")

MessageTransform = Callable[[str, int, bytes], bytes]  # (topic, index on that topic, data) -> data


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


class Digests:
    """Per-topic running SHA-256 of the messages, in the order they are fed."""

    def __init__(self) -> None:
        self._h: dict[str, "hashlib._Hash"] = {}
        self.counts: dict[str, int] = {}

    def add(self, topic: str, sequence: int, log_time: int, publish_time: int, data: bytes) -> None:
        h = self._h.get(topic)
        if h is None:
            h = self._h[topic] = hashlib.sha256()
            self.counts[topic] = 0
        h.update(_REC.pack(sequence, log_time, publish_time, len(data)))
        h.update(data)
        self.counts[topic] += 1

    def record(self) -> dict[str, str]:
        out = {"version": SEAL_VERSION}
        for topic in sorted(self._h):
            out[f"digest:{topic}"] = self._h[topic].hexdigest()
            out[f"count:{topic}"] = str(self.counts[topic])
        return out


def metrics_record(metrics: dict) -> dict[str, str]:
    """Metrics as an MCAP metadata map: one JSON value per key (NaN written as NaN)."""
    return {k: json.dumps(v if not (isinstance(v, float) and math.isnan(v)) else float("nan")) for k, v in sorted(metrics.items())}


def parse_metrics_record(rec: dict[str, str]) -> dict:
    return {k: json.loads(v) for k, v in rec.items()}


def copy_log(src: str | Path, dst: str | Path, *, extra_metadata: dict[str, dict[str, str]] | None = None,
             transform: MessageTransform | None = None, replace_attachments: dict[str, bytes] | None = None) -> Digests:
    """Copy a complete MCAP ``src`` to ``dst``; returns the digests of the messages written."""
    src, dst = Path(src), Path(dst)
    digests = Digests()
    per_topic: dict[str, int] = {}
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        reader = SeekingReader(fin)
        header = reader.get_header()
        summary = reader.get_summary()
        if summary is None:
            raise ValueError(f"{src}: no summary section; seal needs a complete log (try hil recover first)")
        w = Writer(fout, compression=CompressionType.ZSTD, chunk_size=16 * 1024)  # small chunks: a cut copy keeps most
        w.start(profile=header.profile, library=header.library)
        for m in reader.iter_metadata():
            w.add_metadata(m.name, dict(m.metadata))
        # before the messages: a copy cut short later still says what it held and scored
        for name, rec in (extra_metadata or {}).items():
            w.add_metadata(name, rec)
        for a in reader.iter_attachments():
            data = (replace_attachments or {}).get(a.name, a.data)
            w.add_attachment(create_time=a.create_time, log_time=a.log_time, name=a.name, media_type=a.media_type, data=data)
        schema_ids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in sorted(summary.schemas.items())}
        channel_ids = {cid: w.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), dict(c.metadata))
                       for cid, c in sorted(summary.channels.items())}
        for _schema, channel, msg in reader.iter_messages(log_time_order=False):
            data = bytes(msg.data)
            if transform is not None:
                i = per_topic.get(channel.topic, 0)
                per_topic[channel.topic] = i + 1
                data = transform(channel.topic, i, data)
            w.add_message(channel_ids[msg.channel_id], log_time=msg.log_time, data=data,
                          publish_time=msg.publish_time, sequence=msg.sequence)
            digests.add(channel.topic, msg.sequence, msg.log_time, msg.publish_time, data)
        w.finish()
    return digests


def message_digests(path: str | Path) -> Digests:
    """The digests of a complete log's messages, computed the way ``seal_log`` records them."""
    d = Digests()
    with open(path, "rb") as f:
        for _schema, channel, msg in SeekingReader(f).iter_messages(log_time_order=False):
            d.add(channel.topic, msg.sequence, msg.log_time, msg.publish_time, bytes(msg.data))
    return d


def seal_log(path: str | Path, metrics: dict, outcome: str = "", sign_key=None,
             digests: Digests | None = None) -> dict[str, str]:
    """Rewrite the log at ``path`` once, adding ``metrics`` and ``seal`` metadata (with the run's ``outcome``:
    finished, aborted, interrupted); returns the seal record. ``sign_key`` (an Ed25519 private key,
    harness.log.signing) adds a signature over the seal, the metadata and the attachments. ``digests``: the
    file's, taken by whoever read it just before (``RunLog.digests``); by default read here."""
    path = Path(path)
    tmp = path.with_name(path.name + ".sealing")
    # the digests cover the messages as they are in the file now; the copy re-derives them while writing
    pre = message_digests(path) if digests is None else digests
    seal = {**pre.record(), "sealed_at": _dt.datetime.now().isoformat(timespec="seconds"), "outcome": outcome}
    metrics_rec = metrics_record(metrics)
    if sign_key is not None:
        with open(path, "rb") as f:
            reader = SeekingReader(f)
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            attachments = {a.name: bytes(a.data) for a in reader.iter_attachments()}
        metadata["metrics"] = metrics_rec
        seal["signature"], seal["public_key"] = signing.sign(sign_key, signing.statement(seal, metadata, attachments))
    try:
        written = copy_log(path, tmp, extra_metadata={"metrics": metrics_rec, "seal": seal})
        if written.record() != pre.record():
            raise RuntimeError(f"{path}: the sealed copy's messages differ from the original's")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return seal
