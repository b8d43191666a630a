"""Sealing a finished run log: the metrics and message digests go into the MCAP itself.

Why a rewrite: the metrics are computed from the complete log (``read_log``
needs the footer and summary), so they exist only after the recorder closed
the file. MCAP has no in-place append after the footer, so ``seal_log`` writes
the file once more: its header, then the ``metrics`` and ``seal`` metadata
records (ahead of the messages, so a copy cut short later keeps them), then
every record of the recorder's data section byte for byte (its metadata,
attachments, schemas, channels, chunks and message indexes: not one message is
decompressed or re-encoded), and a summary section whose indexes point at the
records' new offsets; then it atomically replaces the original. The chunks
stay the recorder's (small ones: ``Recorder``'s chunk size), so a cut or
damaged copy loses as little as the recorded file would.

``seal`` holds, per channel, the message count and a SHA-256 over each
message's (sequence, log_time, publish_time, data) in file order, so ``hil
audit`` can tell that no message was changed, dropped or added since the run.
``copy_log`` is a copy record for record through mcap's writer with an optional
per-message transform (tests use it to forge a tampered but well-formed log).
"""

from __future__ import annotations

import bisect
import datetime as _dt
import hashlib
import io
import json
import math
import os
import struct
import zlib
from pathlib import Path
from typing import Callable

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import (
    AttachmentIndex,
    ChunkIndex,
    DataEnd,
    Footer,
    Metadata,
    MetadataIndex,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC as MAGIC
from mcap.writer import CompressionType, Writer

from harness.log import signing

SEAL_VERSION = "1"
_REC = struct.Struct("<IQQI")
RECORD_FRAME = struct.Struct("<BQ")  # every MCAP record starts with its opcode and content length
# every log's chunks (the recorder's, copy_log's) close at this size: small, so that a log cut short or damaged
# in one chunk loses only that chunk's few hundred messages; sealing keeps the recorder's chunks as they are
CHUNK_BYTES = 16 * 1024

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
        w = Writer(fout, compression=CompressionType.ZSTD, chunk_size=CHUNK_BYTES)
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


def with_metadata_in_front(src: str | Path, dst: str | Path, extra_metadata: dict[str, dict[str, str]]) -> None:
    """Write ``src`` (a complete MCAP) to ``dst`` with ``extra_metadata`` records right after its header, every
    other record of its data section copied byte for byte (but metadata of the same names: a log sealed again
    keeps only its new seal), and its summary's indexes moved to match."""
    raw = Path(src).read_bytes()
    data = memoryview(raw)
    summary = SeekingReader(io.BytesIO(raw)).get_summary()  # the bytes read once, for both
    header_end, data_end_at = _data_section(src, data, summary)
    front, added = _front(extra_metadata, header_end)
    kept = _kept_spans(src, data, header_end, data_end_at, extra_metadata)
    starts, lands, place = [], [], header_end + len(front)
    for a, e in kept:
        starts.append(a)
        lands.append(place)
        place += e - a

    def moved(offset: int) -> int:
        if offset < header_end:
            return offset
        i = bisect.bisect_right(starts, offset) - 1
        return lands[i] + offset - starts[i]

    summary_at = place + RECORD_FRAME.size + 4  # after the data end record
    summary_bytes, offset_start = _summary(_moved_groups(summary, moved, added, extra_metadata), summary_at)
    crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_at, offset_start), zlib.crc32(summary_bytes))
    tail = RecordBuilder()
    Footer(summary_start=summary_at, summary_offset_start=offset_start, summary_crc=crc).write(tail)
    end = RecordBuilder()
    DataEnd(data_section_crc=0).write(end)  # as mcap's writer by default: the chunks carry their own CRCs
    with open(dst, "wb") as out:
        out.write(data[:header_end])
        out.write(front)
        for a, e in kept:
            out.write(data[a:e])
        for part in (end.end(), summary_bytes, tail.end(), MAGIC):
            out.write(part)


def _data_section(src, data: memoryview, summary) -> tuple[int, int]:
    """(where the header ends, where the data end record starts) of a complete MCAP, else ValueError."""
    if summary is None or bytes(data[:8]) != MAGIC or bytes(data[-8:]) != MAGIC:
        raise ValueError(f"{src}: not a complete MCAP (no summary section); seal needs one (try hil recover first)")
    footer_at = len(data) - 8 - RECORD_FRAME.size - 20
    opcode, _ = RECORD_FRAME.unpack_from(data, footer_at)
    summary_start = struct.unpack_from("<Q", data, footer_at + RECORD_FRAME.size)[0]
    data_end_at = summary_start - RECORD_FRAME.size - 4
    if (opcode != Opcode.FOOTER or summary_start == 0
            or RECORD_FRAME.unpack_from(data, data_end_at)[0] != Opcode.DATA_END):
        raise ValueError(f"{src}: its footer does not point at a summary after the data section")
    return 8 + RECORD_FRAME.size + RECORD_FRAME.unpack_from(data, 8)[1], data_end_at


def _front(extra_metadata: dict[str, dict[str, str]], header_end: int) -> tuple[bytes, list[MetadataIndex]]:
    """The new metadata records' bytes, and their indexes where they land (right after the header)."""
    b = RecordBuilder()
    added: list[MetadataIndex] = []
    for name, rec in extra_metadata.items():
        at = b.count
        Metadata(name=name, metadata=rec).write(b)
        added.append(MetadataIndex(offset=header_end + at, length=b.count - at, name=name))
    return b.end(), added


def _kept_spans(src, data: memoryview, header_end: int, data_end_at: int, names) -> list[tuple[int, int]]:
    """The data section's records after the header as (start, end) spans, neighbours merged, without the
    metadata records of ``names`` (superseded)."""
    kept: list[tuple[int, int]] = []
    at = header_end
    while at < data_end_at:
        op, length = RECORD_FRAME.unpack_from(data, at)
        end = at + RECORD_FRAME.size + length
        if end > data_end_at:
            raise ValueError(f"{src}: a record runs past the data section's end")
        superseded = False
        if op == Opcode.METADATA:
            name_at = at + RECORD_FRAME.size + 4  # the record's name: a u32 length, then the bytes
            n = struct.unpack_from("<I", data, name_at - 4)[0]
            superseded = bytes(data[name_at:name_at + n]).decode() in names
        if not superseded:
            if kept and kept[-1][1] == at:
                kept[-1] = (kept[-1][0], end)
            else:
                kept.append((at, end))
        at = end
    return kept


def _moved_groups(summary, moved, added: list[MetadataIndex], names) -> list[tuple[int, list]]:
    """The summary's records, one group per kind as mcap's writer lays them out, their offsets ``moved``; the
    metadata indexes ``added`` first, those of ``names`` dropped, the statistics' count to match."""
    dropped = {m.name for m in summary.metadata_indexes if m.name in names}
    n_dropped = sum(m.name in dropped for m in summary.metadata_indexes)
    chunks = [ChunkIndex(message_start_time=c.message_start_time, message_end_time=c.message_end_time,
                         chunk_start_offset=moved(c.chunk_start_offset), chunk_length=c.chunk_length,
                         message_index_offsets={k: moved(v) for k, v in c.message_index_offsets.items()},
                         message_index_length=c.message_index_length, compression=c.compression,
                         compressed_size=c.compressed_size, uncompressed_size=c.uncompressed_size)
              for c in summary.chunk_indexes]
    attachments = [AttachmentIndex(offset=moved(a.offset), length=a.length, log_time=a.log_time,
                                   create_time=a.create_time, data_size=a.data_size, name=a.name,
                                   media_type=a.media_type) for a in summary.attachment_indexes]
    metadata = added + [MetadataIndex(offset=moved(m.offset), length=m.length, name=m.name)
                        for m in summary.metadata_indexes if m.name not in dropped]
    st = summary.statistics
    stats = None if st is None else Statistics(
        message_count=st.message_count, schema_count=st.schema_count, channel_count=st.channel_count,
        attachment_count=st.attachment_count, metadata_count=st.metadata_count + len(added) - n_dropped,
        chunk_count=st.chunk_count, message_start_time=st.message_start_time, message_end_time=st.message_end_time,
        channel_message_counts=dict(st.channel_message_counts))
    return [(Opcode.SCHEMA, list(summary.schemas.values())), (Opcode.CHANNEL, list(summary.channels.values())),
            (Opcode.STATISTICS, [] if stats is None else [stats]), (Opcode.CHUNK_INDEX, chunks),
            (Opcode.ATTACHMENT_INDEX, attachments), (Opcode.METADATA_INDEX, metadata)]


def _summary(groups: list[tuple[int, list]], summary_at: int) -> tuple[bytes, int]:
    """The summary section's bytes (the groups, then a SummaryOffset per group) and where its offsets start."""
    sb = RecordBuilder()
    offsets = []
    for op, records in groups:
        start = sb.count
        for r in records:
            r.write(sb)
        offsets.append(SummaryOffset(group_opcode=op, group_start=summary_at + start, group_length=sb.count - start))
    offset_start = summary_at + sb.count
    for o in offsets:
        o.write(sb)
    return sb.end(), offset_start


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
    # the digests cover the messages as they are in the file now; the copy leaves their bytes as they are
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
        with_metadata_in_front(path, tmp, {"metrics": metrics_rec, "seal": seal})
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return seal
