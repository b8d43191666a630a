"""Reading a run log back: one MCAP file -> numpy arrays per channel.

Channels are found by topic suffix (``/<ns>/state`` -> ``state``) and checked
against the schema the wire contract puts on that channel, so the reader works
for any namespace. Payloads are decoded with ``harness.contract.wire``'s decoders; the
MCAP message ``sequence`` is the publisher's seq, ``log_time`` the recorder's
receive time, and stamps come from the payload headers (the run clock).

Rows keep the file's log-time order (the order the recorder received them);
pair rows by seq/state_seq rather than by index.
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, NamedTuple

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Chunk

from harness.contract import wire
from harness.contract.errors import LogError
from harness.log.integrity import chunk_data, diagnose
from harness.log.seal import RECORD_FRAME, Digests


def _recover_hint(path: Path) -> str:
    fixed = path.with_name(path.stem + ".recovered.mcap")
    return f"if the recorder was killed or the disk filled, rewrite it with: hil recover {path} {fixed}"


# ------------------------------------------------------------------------------ series


def _i64(values: list[int]) -> np.ndarray:
    return np.asarray(values, dtype=np.int64)


def _rows(values: list[np.ndarray], path: Path, what: str) -> np.ndarray:
    if not values:
        return np.zeros((0, 0))
    try:
        return np.stack(values)
    except ValueError:
        sizes = sorted({len(v) for v in values})
        raise LogError(f"{path}: {what} rows have different lengths {sizes}") from None


@dataclass
class StateSeries:
    """``sensor_msgs/JointState`` on ``state`` (or ``state_raw``). Arrays are (N,) or (N, nq)."""

    seq: np.ndarray
    stamp_ns: np.ndarray
    log_time_ns: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    effort: np.ndarray  # torque applied by the plant, Nm
    names: tuple[str, ...] = ()
    # state_raw: the robot's own clock at each sample, ns (wire.robot_time_of its frame_id); -1 where none
    robot_time_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    def __len__(self) -> int:
        return len(self.seq)


@dataclass
class CommandSeries:
    seq: np.ndarray
    state_seq: np.ndarray
    stamp_ns: np.ndarray
    log_time_ns: np.ndarray
    effort: np.ndarray  # (N, nq) Nm, gravity included; a command of another length is a row of NaN here
    lengths: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # (N,) values each one carried

    def __len__(self) -> int:
        return len(self.seq)


@dataclass
class ReferenceSeries:
    seq: np.ndarray
    state_seq: np.ndarray
    stamp_ns: np.ndarray
    log_time_ns: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    ee: np.ndarray  # (N, 3) desired end-effector position, m

    def __len__(self) -> int:
        return len(self.seq)


@dataclass
class EstimateSeries:
    seq: np.ndarray
    state_seq: np.ndarray
    stamp_ns: np.ndarray
    log_time_ns: np.ndarray
    disturbance: np.ndarray
    predicted_state: np.ndarray
    solve_time_s: np.ndarray
    solver_status: list[str]
    plan_delay_s: np.ndarray  # the latency each step planned for (0 for a controller that does not)

    def __len__(self) -> int:
        return len(self.seq)


class LoggedEvent(NamedTuple):
    stamp_ns: int
    seq: int
    event: wire.Event


class LoggedStatus(NamedTuple):
    stamp_ns: int
    seq: int
    status: wire.Status


@dataclass
class ChannelInfo:
    topic: str
    schema: str  # "" when the channel has none
    count: int
    channel: str | None  # wire channel suffix, None for a topic that is not one
    id: int = 0  # the MCAP channel id
    namespace: str | None = None  # the run namespace of a wire channel


@dataclass
class RunLog:
    path: Path
    profile: str
    states: StateSeries
    states_raw: StateSeries
    commands: CommandSeries
    references: ReferenceSeries
    estimates: EstimateSeries
    events: list[LoggedEvent]
    statuses: list[LoggedStatus]
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]
    channels: list[ChannelInfo]
    start_ns: int  # first message log time (receive clock, ns since the epoch)
    end_ns: int  # last message log time
    namespace: str | None = None
    undecodable: dict[str, int] = field(default_factory=dict)  # topic -> payloads that did not decode
    # every message of the file (all namespaces), as a seal records them (harness.log.seal): taken on the read
    # that scoring makes anyway, so sealing reads the file once more (to copy it), not twice
    digests: Digests = field(default_factory=Digests)

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9 if self.end_ns > self.start_ns else 0.0


# ------------------------------------------------------------------------------ reading


def channel_of_topic(topic: str, schema: str) -> tuple[str | None, str | None]:
    """(namespace, channel suffix) of a topic that carries a wire channel, else (None, None)."""
    ns, _, suffix = topic.strip("/").rpartition("/")
    if suffix in wire.CHANNEL_TYPES and wire.CHANNEL_TYPES[suffix].SCHEMA == schema and ns:
        return ns, suffix
    return None, None


def channels_of(summary) -> list[ChannelInfo]:
    """Every channel of an MCAP summary, by id, with its schema name, message count and wire channel."""
    counts = dict(summary.statistics.channel_message_counts) if summary.statistics else {}
    out = []
    for cid, ch in sorted(summary.channels.items()):
        schema = summary.schemas[ch.schema_id].name if ch.schema_id in summary.schemas else ""
        ns, suffix = channel_of_topic(ch.topic, schema)
        out.append(ChannelInfo(ch.topic, schema, counts.get(cid, 0), suffix, cid, ns))
    return out


def summary_channels(reader: SeekingReader, path: Path, missing: str) -> list[ChannelInfo]:
    """The channels of an opened log's summary; LogError with ``missing`` (why, what to do) when it has none."""
    summary = reader.get_summary()
    if summary is None:
        raise LogError(f"{path}: {missing}")
    return channels_of(summary)


def namespace_of(path: Path, infos: list[ChannelInfo], wanted: str | None, how: str = "ns=") -> str | None:
    """The run namespace to read: ``wanted``, else the only one the log holds (LogError when it holds several)."""
    if wanted is not None:
        return wanted.strip("/")
    namespaces = sorted({c.namespace for c in infos if c.namespace is not None})
    if len(namespaces) > 1:
        raise LogError(f"{path}: holds several namespaces ({', '.join(namespaces)}); pick one with {how}")
    return namespaces[0] if namespaces else None


def check_complete(path: Path) -> None:
    """LogError unless ``path`` is a sound log (``harness.log.integrity.diagnose``), with the way out."""
    damage = diagnose(path)
    if damage is not None:
        raise LogError(f"{path}: {damage}; {_recover_hint(path)}")


def read_log(path: str | Path, ns: str | None = None) -> RunLog:
    """Read a complete run log. ``ns`` picks a namespace when a file holds several.

    Raises ``LogError`` for a missing, non-MCAP, truncated or inconsistent file.
    """
    path = Path(path)
    check_complete(path)
    try:
        with open(path, "rb") as f:
            return _read(path, f, ns)
    except LogError:
        raise
    except Exception as exc:  # mcap raises several types (McapError, EndOfFile, struct.error, zstd errors)
        raise LogError(f"{path}: unreadable MCAP ({type(exc).__name__}: {exc}); {_recover_hint(path)}") from exc


def _read(path: Path, f, ns_wanted: str | None) -> RunLog:
    reader = SeekingReader(f, validate_crcs=True)  # a chunk that fails its CRC is damage, never data
    header = reader.get_header()
    summary = reader.get_summary()
    if summary is None:
        raise LogError(f"{path}: MCAP file without a summary section; {_recover_hint(path)}")
    infos = channels_of(summary)
    ns_wanted = namespace_of(path, infos, ns_wanted)
    by_id = {c.id: c.channel for c in infos if c.namespace is not None and c.namespace == ns_wanted}  # id -> suffix

    rows: dict[str, list] = {c: [] for c in wire.CHANNEL_TYPES}
    undecodable: dict[str, int] = {}
    digests = Digests()
    # in file order, then each channel's rows sorted by log time (stable: file order among equal times), which
    # is the order log_time_order=True gives them; its heap over every message was a third of a read
    for channel_id, sequence, log_time, publish_time, data in _file_order(reader, f, summary):
        topic = summary.channels[channel_id].topic
        digests.add(topic, sequence, log_time, publish_time, data)
        suffix = by_id.get(channel_id)
        if suffix is None:
            continue
        try:
            msg = wire.decode(suffix, data)
        except wire.WireError:
            undecodable[topic] = undecodable.get(topic, 0) + 1
            continue
        rows[suffix].append((sequence, log_time, msg))
    for kept in rows.values():
        kept.sort(key=_log_time)

    metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    attachments = {a.name: bytes(a.data) for a in reader.iter_attachments()}
    st = summary.statistics
    return RunLog(
        path=path,
        profile=header.profile,
        states=_states(rows[wire.STATE], path),
        states_raw=_states(rows[wire.STATE_RAW], path),
        commands=_commands(rows[wire.COMMAND], len(rows[wire.STATE][0][2].position) if rows[wire.STATE] else None),
        references=_references(rows[wire.REFERENCE], path),
        estimates=_estimates(rows[wire.ESTIMATE], path),
        events=[LoggedEvent(m.stamp_ns, s, m) for s, _, m in rows[wire.EVENT]],
        statuses=[LoggedStatus(m.stamp_ns, s, m) for s, _, m in rows[wire.STATUS]],
        metadata=metadata,
        attachments=attachments,
        channels=infos,
        start_ns=st.message_start_time if st else 0,
        end_ns=st.message_end_time if st else 0,
        namespace=ns_wanted,
        undecodable=undecodable,
        digests=digests,
    )


_MESSAGE = struct.Struct("<BQHIQQ")  # a Message record's opcode, length, channel id, sequence, log and publish time


def _file_order(reader: SeekingReader, f, summary) -> Iterator[tuple[int, int, int, int, bytes]]:
    """(channel id, sequence, log time, publish time, data) of every message, in file order.

    Each chunk is read and CRC-checked with mcap's records, then its messages are cut out of the decompressed
    bytes with one struct call each: mcap's per-field reads were half of a log's read."""
    if not summary.chunk_indexes:  # no index: mcap's linear reader
        for _schema, channel, m in reader.iter_messages(log_time_order=False):
            yield channel.id, m.sequence, m.log_time, m.publish_time, m.data
        return
    for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        f.seek(index.chunk_start_offset)
        raw = f.read(index.chunk_length)  # the summary's length, which diagnose found to be the record's own
        chunk = Chunk.read(ReadDataStream(io.BytesIO(raw[RECORD_FRAME.size:])))
        data = chunk_data(chunk, index.chunk_start_offset)
        at, end, head = 0, len(data), _MESSAGE.size
        while at < end:
            op, length = RECORD_FRAME.unpack_from(data, at)
            if op == Opcode.MESSAGE:
                _, _, channel_id, sequence, log_time, publish_time = _MESSAGE.unpack_from(data, at)
                yield channel_id, sequence, log_time, publish_time, data[at + head:at + RECORD_FRAME.size + length]
            at += RECORD_FRAME.size + length
        if at != end:
            raise ValueError(f"chunk at {index.chunk_start_offset}: its last record runs past its end")


def _log_time(row: tuple) -> int:
    return row[1]


def _states(rows: list, path: Path) -> StateSeries:
    return StateSeries(
        seq=_i64([s for s, _, _ in rows]),
        stamp_ns=_i64([m.stamp_ns for _, _, m in rows]),
        log_time_ns=_i64([t for _, t, _ in rows]),
        q=_rows([m.position for _, _, m in rows], path, "state position"),
        dq=_rows([m.velocity for _, _, m in rows], path, "state velocity"),
        effort=_rows([m.effort for _, _, m in rows], path, "state effort"),
        names=rows[0][2].name if rows else (),
        robot_time_ns=_i64([-1 if (t := wire.robot_time_of(m.frame_id)) is None else t for _, _, m in rows]),
    )


def _commands(rows: list, nq: int | None) -> CommandSeries:
    """Commands as the controller sent them, of any length: a command is the controller's output, not the
    harness's, so one of the wrong length is a finding about the run (rule ``command_shape``), never a log
    that cannot be read. ``nq``: the joints the plant's states carry (None: the length most commands have)."""
    lengths = _i64([len(m.effort) for _, _, m in rows])
    if nq is None:
        nq = int(np.bincount(lengths).argmax()) if len(rows) else 0
    if len(rows) and bool((lengths == nq).all()):
        effort = np.stack([m.effort for _, _, m in rows])
    else:
        effort = np.full((len(rows), nq), np.nan)
        for i, (_, _, m) in enumerate(rows):
            if len(m.effort) == nq:
                effort[i] = m.effort
    return CommandSeries(
        seq=_i64([s for s, _, _ in rows]),
        state_seq=_i64([m.state_seq for _, _, m in rows]),
        stamp_ns=_i64([m.stamp_ns for _, _, m in rows]),
        log_time_ns=_i64([t for _, t, _ in rows]),
        effort=effort,
        lengths=lengths,
    )


def _references(rows: list, path: Path) -> ReferenceSeries:
    return ReferenceSeries(
        seq=_i64([s for s, _, _ in rows]),
        state_seq=_i64([m.state_seq for _, _, m in rows]),
        stamp_ns=_i64([m.stamp_ns for _, _, m in rows]),
        log_time_ns=_i64([t for _, t, _ in rows]),
        q=_rows([m.position for _, _, m in rows], path, "reference position"),
        dq=_rows([m.velocity for _, _, m in rows], path, "reference velocity"),
        ddq=_rows([m.acceleration for _, _, m in rows], path, "reference acceleration"),
        ee=_rows([m.ee_position for _, _, m in rows], path, "reference ee_position") if rows else np.zeros((0, 3)),
    )


def _estimates(rows: list, path: Path) -> EstimateSeries:
    return EstimateSeries(
        seq=_i64([s for s, _, _ in rows]),
        state_seq=_i64([m.state_seq for _, _, m in rows]),
        stamp_ns=_i64([m.stamp_ns for _, _, m in rows]),
        log_time_ns=_i64([t for _, t, _ in rows]),
        disturbance=_rows([m.disturbance for _, _, m in rows], path, "estimate disturbance"),
        predicted_state=_rows([m.predicted_state for _, _, m in rows], path, "estimate predicted_state"),
        solve_time_s=np.asarray([m.solve_time_s for _, _, m in rows], dtype=float),
        solver_status=[m.solver_status for _, _, m in rows],
        plan_delay_s=np.asarray([m.plan_delay_s for _, _, m in rows], dtype=float),
    )
