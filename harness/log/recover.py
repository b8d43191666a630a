"""Salvaging a run log that did not finish (recorder killed, disk full, power cut).

Such a file has the header, the records written so far and, usually, half a
chunk at the end; no summary and no footer, so indexed readers refuse it.
``recover`` reads it front to back with mcap's ``StreamReader`` and writes
every complete record it can use (schemas, channels, messages, metadata,
attachments) into a fresh file with mcap's ``Writer``, which adds the indexes,
summary and footer. A chunk whose bytes are all there but do not decompress
or fail their CRC is skipped and counted; the first incomplete record ends the
scan, and what follows it is reported as lost.

Original message fields (log/publish time, sequence, bytes) are kept as they are.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.summary import Summary
from mcap.writer import MCAP0_MAGIC as MCAP_MAGIC
from mcap.writer import CompressionType, Writer

from harness.contract.errors import LogError
from harness.log.integrity import attachment_damage, diagnose
from harness.log.seal import CHUNK_BYTES, RECORD_FRAME

_EOF = "end of file"


@dataclass
class RecoverSummary:
    src: Path
    dst: Path
    complete: bool  # the source already had a footer (nothing was lost)
    messages: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    schemas: int = 0
    channels: int = 0
    metadata: int = 0
    attachments: int = 0
    chunks: int = 0
    chunks_corrupt: int = 0
    records_damaged: int = 0  # records whose frame was intact but whose content did not parse (skipped)
    resyncs: int = 0  # damaged frames skipped up to the next sound chunk
    bytes_skipped: int = 0  # in those skips
    orphan_messages: int = 0  # messages whose channel record was lost
    bytes_read: int = 0  # of the source, up to the end of the last complete record
    bytes_lost: int = 0  # after it: the cut record and anything behind it
    stopped_because: str = ""
    damage: str | None = None  # what every log tool says is wrong with the source (integrity.diagnose)
    first_log_time_ns: int = 0
    last_log_time_ns: int = 0

    def __str__(self) -> str:
        lines = [
            f"recovered {self.src} -> {self.dst}",
            f"  source: {'complete (had a footer)' if self.complete else 'incomplete: ' + self.stopped_because}",
            f"  damage: {self.damage or 'none found'}",
            f"  kept: {self.messages} messages on {self.channels} channels ({self.schemas} schemas), "
            f"{self.metadata} metadata, {self.attachments} attachments, {self.chunks} chunks",
        ]
        for topic, n in sorted(self.per_topic.items()):
            lines.append(f"    {topic}: {n}")
        if self.last_log_time_ns > self.first_log_time_ns:
            lines.append(f"  messages span {(self.last_log_time_ns - self.first_log_time_ns) / 1e9:.3f} s of log time")
        lost = []
        if self.bytes_lost:
            lost.append(f"{self.bytes_lost} bytes at the end (a cut record)")
        if self.chunks_corrupt:
            lost.append(f"{self.chunks_corrupt} corrupt chunk(s)")
        if self.records_damaged:
            lost.append(f"{self.records_damaged} damaged record(s)")
        if self.resyncs:
            lost.append(f"{self.bytes_skipped} bytes of damaged framing, skipped to the next sound record ({self.resyncs}x)")
        if self.orphan_messages:
            lost.append(f"{self.orphan_messages} messages without a channel record")
        if not lost:
            lost.append("nothing in the file" + ("" if self.complete else
                        " (what the writer had not yet flushed, at most its chunk interval, never reached it)"))
        lines.append(f"  lost: {', '.join(lost)}")
        return "\n".join(lines)


_OPCODES = set(range(0x01, 0x10))  # header .. data end: every top-level record MCAP defines
_CHUNK = 0x06


def _parse(frame: bytes) -> object:
    """The one record in ``frame`` (opcode, length, content); raises when it does not parse."""
    return next(StreamReader(io.BytesIO(frame), skip_magic=True, emit_chunks=True, record_size_limit=None).records)


def _sound(data: bytes, at: int) -> bool:
    """A record starts at ``at``: it parses (a chunk also passes its CRC), and the two frames after it are
    plausible (known opcode, inside the file), or the file ends cleanly after it."""
    for hop in range(3):
        if at == len(data) - len(MCAP_MAGIC) and data[at:] == MCAP_MAGIC:
            return hop > 0
        if at + 9 > len(data):
            return False
        op, length = RECORD_FRAME.unpack_from(data, at)
        end = at + 9 + length
        if op not in _OPCODES or end > len(data):
            return False
        if hop == 0:
            try:
                rec = _parse(data[at:end])
                if isinstance(rec, Chunk):
                    breakup_chunk(rec, validate_crc=True)
            except Exception:
                return False
            if isinstance(rec, Footer):
                return True
        at = end
    return True


def _next_record(f, start: int, size: int) -> int | None:
    """The offset of the next sound record at or after ``start``: where reading can go on after a record whose
    frame was damaged."""
    f.seek(start)
    data = f.read(size - start)  # to the end of the file: _sound recognises its closing magic
    for at in range(len(data) - 9):
        if data[at] in _OPCODES and _sound(data, at):
            return start + at
    return None


def _records(f, size: int, summary: RecoverSummary) -> Iterator[object]:
    """Every top-level record that survives. A record that does not parse but whose frame is intact is skipped;
    a damaged frame (an unknown opcode, a length past the end, a length that lands on no record) is skipped up
    to the next sound record, so one bad record costs that record, not the rest of the file."""
    pos = len(MCAP_MAGIC)
    while pos < size:
        f.seek(pos)
        head = f.read(9)
        if len(head) < 9:
            summary.stopped_because = _EOF
            return
        op, length = RECORD_FRAME.unpack(head)
        end = pos + 9 + length
        if op not in _OPCODES or end > size:
            nxt = _next_record(f, pos + 1, size)
            if nxt is None:  # a cut record at the end (a killed writer), or damage with nothing sound after it
                summary.stopped_because = _EOF if op in _OPCODES else f"unreadable record at byte {pos}"
                return
            summary.bytes_skipped += nxt - pos
            summary.resyncs += 1
            pos = nxt
            continue
        f.seek(pos)
        frame = f.read(9 + length)
        nxt_head = f.read(9)
        if len(nxt_head) == 9 and (nxt_head[0] not in _OPCODES or end + 9 + RECORD_FRAME.unpack(nxt_head)[1] > size):
            # what follows is no record: this one's length was damaged (a record that parses anyway, like a
            # metadata map, would swallow what comes after it). Drop it and pick up at the next sound record.
            nxt = _next_record(f, pos + 1, size)
            if nxt is not None and nxt < end:
                summary.records_damaged += 1
                summary.bytes_skipped += nxt - pos
                summary.resyncs += 1
                pos = nxt
                continue
        try:
            record = _parse(frame)
        except Exception:  # its own content is damaged; its frame says where the next record starts
            summary.records_damaged += 1
            pos = end
            continue
        if isinstance(record, Attachment) and attachment_damage(frame[RECORD_FRAME.size:], pos):
            summary.records_damaged += 1  # damage is not data: an attachment failing its CRC is not kept
            pos = end
            continue
        summary.bytes_read = end
        yield record
        pos = end
        if isinstance(record, Footer):
            return


def recover(src: str | Path, dst: str | Path) -> RecoverSummary:
    """Rewrite ``src`` (a possibly truncated MCAP) into a valid MCAP at ``dst``.

    Raises ``ValueError`` when ``src`` is not an MCAP file at all, ``OSError``
    when it cannot be read or ``dst`` cannot be written.
    """
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise ValueError(f"recover: source and destination are the same file ({src})")
    total = os.path.getsize(src)
    summary = RecoverSummary(src=src, dst=dst, complete=False)
    try:
        summary.damage = diagnose(src)
    except LogError as exc:  # not an MCAP at all: said below, as recover says it
        summary.damage = str(exc)
    with open(src, "rb") as fin:
        head = fin.read(8)
        if head != MCAP_MAGIC:
            raise ValueError(f"{src}: not an MCAP file (it does not start with the MCAP magic)")
        known = _summary_of(fin)
        records = _records(fin, total, summary)
        first = next(records, None)
        if not isinstance(first, Header):
            raise ValueError(f"{src}: no MCAP header record ({summary.stopped_because or 'unexpected record'})")
        tmp = dst.with_name(dst.name + ".partial")
        try:
            with open(tmp, "wb") as fout:
                writer = Writer(fout, compression=CompressionType.ZSTD, chunk_size=CHUNK_BYTES)
                library = f"{first.library}; recovered by hil recover" if first.library else "hil recover"
                writer.start(profile=first.profile, library=library)
                _copy(records, writer, summary, known)
                writer.finish()
            os.replace(tmp, dst)  # dst only ever holds a complete file
        finally:
            tmp.unlink(missing_ok=True)
    summary.bytes_lost = 0 if summary.complete else max(0, total - summary.bytes_read - summary.bytes_skipped)
    if summary.stopped_because == _EOF:
        summary.stopped_because = (f"the file ends inside a record ({summary.bytes_lost} bytes of it)" if summary.bytes_lost
                                   else "the file ends after a complete record, without a footer")
    return summary


def _summary_of(f) -> Summary | None:
    """The file's summary section when its footer and summary are intact (CRC-checked), else None; the stream
    is left where it was."""
    at = f.tell()
    try:
        f.seek(0)
        return SeekingReader(f, validate_crcs=True).get_summary()
    except Exception:  # truncated, or the end of the file damaged: the records alone then
        return None
    finally:
        f.seek(at)


def _copy(records: Iterator[object], writer: Writer, s: RecoverSummary, known: Summary | None = None) -> None:
    """Every message that survives into ``writer``. ``known``: the source's intact summary, whose schemas and
    channels come first: a channel's record sits in the chunk where the recorder first used it, and a damaged
    chunk would otherwise orphan every later message of the channels it introduced."""
    schema_ids: dict[int, int] = {}  # source id -> destination id
    channel_ids: dict[int, int] = {}
    topics: dict[int, str] = {}
    in_summary = False  # after DataEnd, schema/channel records are repeats

    def schema(r: Schema) -> None:
        if r.id not in schema_ids:
            schema_ids[r.id] = writer.register_schema(r.name, r.encoding, r.data)
            s.schemas += 1

    def channel(r: Channel) -> None:
        if r.id in channel_ids:
            return
        if r.schema_id != 0 and r.schema_id not in schema_ids:
            return  # its schema is lost; its messages become orphans
        channel_ids[r.id] = writer.register_channel(r.topic, r.message_encoding, schema_ids.get(r.schema_id, 0),
                                                    dict(r.metadata))
        topics[r.id] = r.topic
        s.channels += 1

    def message(r: Message) -> None:
        cid = channel_ids.get(r.channel_id)
        if cid is None:
            s.orphan_messages += 1
            return
        writer.add_message(cid, log_time=r.log_time, data=r.data, publish_time=r.publish_time, sequence=r.sequence)
        s.messages += 1
        topic = topics[r.channel_id]
        s.per_topic[topic] = s.per_topic.get(topic, 0) + 1
        s.first_log_time_ns = r.log_time if s.messages == 1 else min(s.first_log_time_ns, r.log_time)
        s.last_log_time_ns = max(s.last_log_time_ns, r.log_time)

    if known is not None:
        for sc in known.schemas.values():
            schema(sc)
        for ch in known.channels.values():
            channel(ch)
    for r in records:
        if isinstance(r, Chunk):
            try:
                inner = breakup_chunk(r, validate_crc=True)
            except Exception:  # bad compression or CRC: the chunk's framing was intact, so go on after it
                s.chunks_corrupt += 1
                continue
            s.chunks += 1
            for x in inner:
                if isinstance(x, Schema):
                    schema(x)
                elif isinstance(x, Channel):
                    channel(x)
                elif isinstance(x, Message):
                    message(x)
        elif isinstance(r, Schema):
            schema(r)
        elif isinstance(r, Channel):
            channel(r)
        elif isinstance(r, Message):
            message(r)
        elif isinstance(r, Metadata) and not in_summary:
            writer.add_metadata(r.name, dict(r.metadata))
            s.metadata += 1
        elif isinstance(r, Attachment) and not in_summary:
            writer.add_attachment(create_time=r.create_time, log_time=r.log_time, name=r.name,
                                  media_type=r.media_type, data=r.data)
            s.attachments += 1
        elif isinstance(r, DataEnd):
            in_summary = True
        elif isinstance(r, Footer):
            s.complete = True
            s.stopped_because = ""
