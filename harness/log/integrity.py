"""One diagnosis of a damaged log, which every log tool gives: ``hil info``, ``check``, ``replay``, ``audit``
and ``recover`` call ``diagnose`` and say its words, so no tool reads on where another one fails.

A log is sound when every byte MCAP can check holds: the magic at both ends; the footer, and the summary
section it points at, pass the footer's CRC; the data section is a run of whole records from the header to
its DataEnd (every length lands on the next record: a flipped length is found here, where mcap's indexed
reader would read on through the summary's offsets); the summary indexes exactly the chunks, metadata and
attachments the data section holds; every chunk decompresses and passes its CRC, every attachment passes
its CRC and every metadata record parses to its own end. Metadata carries no CRC in MCAP: a changed value
inside one is the seal's and the signature's to find (``hil audit``).
"""

from __future__ import annotations

import io
import mmap
import struct
import zlib
from pathlib import Path

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Chunk, Metadata
from mcap.writer import MCAP0_MAGIC as MAGIC

from harness.contract.errors import LogError
from harness.log.seal import RECORD_FRAME

_OPCODES = set(range(0x01, 0x10))  # header .. data end: every record MCAP defines
_FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary start, summary offset start, summary CRC
_FOOTER_AT = len(MAGIC) + _FOOTER.size  # from the end of the file
_U64 = struct.Struct("<Q")
_U32 = struct.Struct("<I")


def chunk_data(chunk: Chunk, at: int) -> bytes:
    """A chunk's records, decompressed and CRC-checked; ValueError naming the chunk's offset when they are not."""
    try:
        if chunk.compression == "zstd":
            data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
        elif chunk.compression == "":
            data = bytes(chunk.data)
        elif chunk.compression == "lz4":  # not the recorder's; mcap's optional dependency, as mcap reads it
            import lz4.frame

            data = lz4.frame.decompress(chunk.data)
        else:
            raise ValueError(f"unknown compression {chunk.compression!r}")
    except Exception as exc:
        raise ValueError(f"the chunk at byte {at} does not decompress ({exc})") from None
    if len(data) != chunk.uncompressed_size or (chunk.uncompressed_crc != 0
                                                and zlib.crc32(data) != chunk.uncompressed_crc):
        raise ValueError(f"the chunk at byte {at} fails its CRC")
    return data


def diagnose(path: str | Path) -> str | None:
    """None when the log at ``path`` is sound, else what is wrong with it, in the words every tool uses.

    LogError when there is no log to diagnose: no such file, unreadable, or not an MCAP file at all."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                raise LogError(f"{path}: not an MCAP file (it does not start with the MCAP magic)")
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
                return _damage(data, f)
    except FileNotFoundError:
        raise LogError(f"{path}: no such file") from None
    except (OSError, ValueError) as exc:  # ValueError: mmap of an empty file
        raise LogError(f"{path}: cannot read: {exc}") from None


def _damage(data, f) -> str | None:
    size = len(data)
    if size < 2 * len(MAGIC) + _FOOTER.size or data[size - len(MAGIC):] != MAGIC:
        return "truncated MCAP file (no footer; the recording did not finish)"
    footer_at = size - _FOOTER_AT
    op, length, summary_start, offsets_start, crc = _FOOTER.unpack_from(data, footer_at)
    if op != Opcode.FOOTER or length != _FOOTER.size - RECORD_FRAME.size:
        return "its footer is damaged (no footer record before the closing magic)"
    if summary_start == 0:
        return "it has no summary section (its footer says so)"
    if not (0 < summary_start <= footer_at) or not (offsets_start == 0 or summary_start <= offsets_start <= footer_at):
        return f"its footer is damaged (it points at bytes {summary_start} and {offsets_start}, outside the summary)"
    if crc != 0 and zlib.crc32(data[summary_start:footer_at + _FOOTER.size - 4]) != crc:
        return "its summary section or footer fails the footer's CRC (a damaged index)"
    records, problem = _data_section(data, summary_start)
    if problem:
        return problem
    problem = _indexed(f, records)
    if problem:
        return problem
    for at, (op, length) in records.items():
        content = data[at + RECORD_FRAME.size:at + RECORD_FRAME.size + length]
        if op == Opcode.CHUNK:
            try:
                chunk_data(Chunk.read(ReadDataStream(io.BytesIO(content))), at)
            except ValueError as exc:
                return str(exc)
            except Exception:
                return f"the chunk at byte {at} does not parse"
        elif op == Opcode.ATTACHMENT:
            problem = attachment_damage(content, at)
            if problem:
                return problem
        elif op == Opcode.METADATA:
            stream = ReadDataStream(io.BytesIO(content))
            try:
                Metadata.read(stream)
                whole = stream.count == length
            except Exception:
                whole = False
            if not whole:
                return f"the metadata record at byte {at} does not parse"
    return None


def _data_section(data, summary_start: int) -> tuple[dict[int, tuple[int, int]], str | None]:
    """Every record of the data section (offset -> opcode, length), walked by its own lengths from the header
    to the DataEnd that ends right where the summary starts."""
    records: dict[int, tuple[int, int]] = {}
    at, before = len(MAGIC), "the header"
    while True:
        if at + RECORD_FRAME.size > summary_start:
            return records, f"the record at byte {at} runs into the summary section (a damaged length)"
        op, length = RECORD_FRAME.unpack_from(data, at)
        end = at + RECORD_FRAME.size + length
        if op not in _OPCODES:
            return records, f"the length of {before} is damaged: no record follows it (opcode {op:#04x} at byte {at})"
        if end > summary_start:
            return records, f"the record at byte {at} runs past the data section's end (a damaged length)"
        if at == len(MAGIC) and op != Opcode.HEADER:
            return records, "it does not start with a header record"
        if op == Opcode.DATA_END:
            if end != summary_start:
                return records, f"the data section ends at byte {end}, the footer says {summary_start}"
            return records, None
        if op in (Opcode.FOOTER, Opcode.HEADER) and at != len(MAGIC):
            return records, f"a {_name(op)} at byte {at}, inside the data section"
        records[at] = (op, length)
        before = f"the {_name(op)} at byte {at}"
        if op == Opcode.METADATA and length >= 4:  # name the record: the seal's, the metrics'
            n = min(_U32.unpack_from(data, at + RECORD_FRAME.size)[0], 64)
            before = f"the metadata record {bytes(data[at + 13:at + 13 + n]).decode(errors='replace')!r} at byte {at}"
        at = end


def _name(op: int) -> str:
    return Opcode(op).name.lower().replace("_", " ") + " record"


def _indexed(f, records: dict[int, tuple[int, int]]) -> str | None:
    """The summary's chunk, attachment and metadata indexes name exactly the records the data section holds."""
    from mcap.reader import SeekingReader

    try:
        f.seek(0)
        summary = SeekingReader(f).get_summary()
    except Exception as exc:
        return f"its summary section does not parse ({type(exc).__name__})"
    if summary is None:
        return "it has no summary section"
    kinds = ((Opcode.CHUNK, "chunk", [(c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes]),
             (Opcode.ATTACHMENT, "attachment", [(a.offset, a.length) for a in summary.attachment_indexes]),
             (Opcode.METADATA, "metadata record", [(m.offset, m.length) for m in summary.metadata_indexes]))
    for op, what, index in kinds:
        held = {at for at, (o, _) in records.items() if o == op}
        for at, length in index:
            if records.get(at, (None, 0))[0] != op or RECORD_FRAME.size + records[at][1] != length:
                return f"the summary indexes a {what} at byte {at} that is not there"
        if held - {at for at, _ in index}:
            return f"the {what} at byte {min(held - {at for at, _ in index})} is not in the summary's index"
    return None


def attachment_damage(content, at: int) -> str | None:
    """What is wrong with the attachment record whose content (after its frame) is ``content``, or None."""
    try:
        pos = 16  # log time, create time
        name_len = _U32.unpack_from(content, pos)[0]
        name = bytes(content[pos + 4:pos + 4 + name_len]).decode(errors="replace")
        pos += 4 + name_len
        pos += 4 + _U32.unpack_from(content, pos)[0]  # media type
        pos += 8 + _U64.unpack_from(content, pos)[0]  # data
        (crc,) = _U32.unpack_from(content, pos)
    except struct.error:
        return f"the attachment at byte {at} does not parse"
    if pos + 4 != len(content):
        return f"the attachment {name} at byte {at} does not parse"
    if crc != 0 and zlib.crc32(content[:pos]) != crc:
        return f"the attachment {name} at byte {at} fails its CRC"
    return None
