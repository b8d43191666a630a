"""The wire contract: key expressions, message definitions and their CDR encoding.

Nothing else in the project hard-codes a topic string or a byte layout; the names that travel inside
the messages (nodes, lifecycle states, event kinds, the final status) are in harness.contract.vocabulary.

Messages are ROS 2 message definitions encoded as XCDR1 little-endian (what ROS 2
and Foxglove read). The arm state is the standard ``sensor_msgs/msg/JointState``;
the rest are project types in the ``hil_msgs`` package, defined below as text so
that the recorder can store them as ``ros2msg`` schemas.

Sequence numbers live outside the payload, in the Zenoh attachment (8 bytes,
little endian), the way DDS keeps RTPS sequence numbers outside the sample and
rosbag2 keeps them in the MCAP message record's ``sequence`` field. That keeps
the state a plain ``JointState``. A command or reference names the state it
answers by that state's sequence number (``state_seq``) inside its payload.

Stamps are nanoseconds on the run clock: plant time in lockstep, wall time
(``time.time_ns()``) in realtime.

The codec is hand-written for these fixed layouts because the control step
runs at 100 Hz..1 kHz; tests check it byte-for-byte against mcap-ros2-support's
generic encoder and decoder. Each message type declares its fields in wire order
(``_Layout``); the first message of a shape (its strings, its arrays' lengths) is
coded field by field and kept as a template, and the next ones of that shape only
have their numbers written into it or read out of it (a property test holds the
two paths to the same bytes, messages and errors).
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from harness.contract.errors import WireError

DEFAULT_NAMESPACE = "hil/arm"
WIRE_VERSION = "1"  # in every ready and start (handshake_detail) and in connect.json; docs/wire.md describes it


def handshake_detail(heard: list[str] | None = None) -> str:
    """The ``detail`` of a ready (the peers heard so far) or a start: ``{"wire": VERSION, "heard": [...]}``."""
    return json.dumps({"wire": WIRE_VERSION, **({"heard": sorted(heard)} if heard is not None else {})})


def parse_handshake(detail: str) -> tuple[str | None, list[str]]:
    """(wire version, peers heard) of a ready or start detail; version None when it states none."""
    try:
        d = json.loads(detail)
    except ValueError:
        return None, [p for p in detail.split(",") if p]
    if not isinstance(d, dict):
        return None, []
    heard = d.get("heard", [])
    return (str(d["wire"]) if "wire" in d else None), [str(p) for p in heard] if isinstance(heard, list) else []

# One suffix per channel. Keys are NS/<suffix>.
STATE = "state"
STATE_RAW = "state_raw"  # the FR3 bridge's 1 kHz stream, for the log only
# a state_raw sample's header frame_id: the robot's own clock at that cycle (libfranka's RobotState.time), which
# advances exactly one cycle per sample where the wall clock stamps jitter (franka-sim runs slower than real time)
ROBOT_TIME_PREFIX = "robot_time_ns="


def robot_time_frame(t_ns: int) -> str:
    return f"{ROBOT_TIME_PREFIX}{t_ns}"


def robot_time_of(frame_id: str) -> int | None:
    """The robot time a state_raw frame_id carries, ns; None for any other frame_id."""
    if not frame_id.startswith(ROBOT_TIME_PREFIX):
        return None
    try:
        return int(frame_id[len(ROBOT_TIME_PREFIX):])
    except ValueError:
        return None
COMMAND = "command"
REFERENCE = "reference"
ESTIMATE = "estimate"
EVENT = "event"
STATUS = "status"
CHANNELS = (STATE, STATE_RAW, COMMAND, REFERENCE, ESTIMATE, EVENT, STATUS)
# Not a channel of the log: a batch of records, each a payload exactly as it would have been put on its own
# channel with its sequence number, the batch's one MAC covering them all, for the recorder only (pack_records;
# docs/wire.md, "Records in batches")
RECORDS = "records"
KEYS = (*CHANNELS, RECORDS)
# In lockstep the recorder hears these channels live and takes every other record from the batches, so
# the per-step state crosses the wire once (plant -> controller), not also to the recorder
LOCKSTEP_HEARD_LIVE = (COMMAND, REFERENCE, ESTIMATE, EVENT, STATUS)
# ... and with a controller the runner started itself (told so by ``--commands-in-batches``), the command
# too: its records come in the controller's batches. An external controller's commands are heard live
LOCKSTEP_HEARD_LIVE_OWN_CONTROLLER = (REFERENCE, ESTIMATE, EVENT, STATUS)


def lockstep_heard_live(commands_in_batches: bool) -> tuple[str, ...]:
    """What the recorder hears live with records in batches (``Scenario.commands_in_batches``)."""
    return LOCKSTEP_HEARD_LIVE_OWN_CONTROLLER if commands_in_batches else LOCKSTEP_HEARD_LIVE


def key(ns: str, channel: str) -> str:
    if channel not in KEYS:
        raise ValueError(f"unknown channel {channel!r}; channels are {', '.join(KEYS)}")
    return f"{ns}/{channel}"


def channel_of(ns: str, key_expr: str) -> str | None:
    """The channel suffix of a key under ``ns``, or None when it is not ours."""
    prefix = ns + "/"
    if not key_expr.startswith(prefix):
        return None
    rest = key_expr[len(prefix):]
    return rest if rest in CHANNELS else None


_COUNT = struct.Struct("<I")
_SIZES = struct.Struct("<HIH")  # channel name, payload and attachment lengths


def pack_records(records: list[tuple[str, bytes, bytes]]) -> bytes:
    """(channel, payload, attachment) records, as one RECORDS payload."""
    parts = [_COUNT.pack(len(records))]
    for channel, payload, att in records:
        name = channel.encode()
        parts += [_SIZES.pack(len(name), len(payload), len(att)), name, payload, att]
    return b"".join(parts)


def unpack_records(data: bytes) -> list[tuple[str, bytes, bytes]]:
    """The records of a RECORDS payload; WireError when it is cut short, overlong or names no channel."""
    try:
        (n,), at, out = _COUNT.unpack_from(data), _COUNT.size, []
        for _ in range(n):
            ln, lp, la = _SIZES.unpack_from(data, at)
            at += _SIZES.size
            end = at + ln + lp + la
            if end > len(data):
                raise WireError(f"{RECORDS}: record {len(out)} runs past the end ({end} > {len(data)} bytes)")
            channel = data[at:at + ln].decode()
            if channel not in CHANNELS:
                raise WireError(f"{RECORDS}: record {len(out)} names no channel ({channel!r})")
            out.append((channel, data[at + ln:at + ln + lp], data[at + ln + lp:end]))
            at = end
    except (struct.error, UnicodeDecodeError) as exc:
        raise WireError(f"{RECORDS}: {exc}") from None
    if at != len(data):
        raise WireError(f"{RECORDS}: {len(data) - at} bytes after the last record")
    return out


def seq_attachment(seq: int) -> bytes:
    return struct.pack("<Q", seq)


def seq_from_attachment(att: bytes | None) -> int | None:
    """The sequence number of a plain (8-byte) or signed (8 + MAC bytes, harness.contract.auth) attachment."""
    if att is None or len(att) not in (8, 24):
        return None
    return struct.unpack_from("<Q", att)[0]


def liveliness_key(ns: str, node: str) -> str:
    """The Zenoh liveliness token a node holds while it lives (the runner's: its processes stop without it)."""
    return f"{ns}/alive/{node}"


# --------------------------------------------------------------------------------------
# Message definitions (ros2msg text, concatenated the way rosbag2 stores them).

_HEADER_DEF = """================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
"""
_POINT_DEF = """================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
"""

SCHEMAS: dict[str, str] = {
    "sensor_msgs/msg/JointState": """std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
""" + _HEADER_DEF,
    "hil_msgs/msg/TorqueCommand": """# Full joint torque, gravity included, in Nm. Answers state number state_seq.
std_msgs/Header header
uint32 state_seq
float64[] effort
""" + _HEADER_DEF,
    "hil_msgs/msg/Reference": """# The reference the controller used for the step answering state_seq.
std_msgs/Header header
uint32 state_seq
float64[] position
float64[] velocity
float64[] acceleration
geometry_msgs/Point ee_position
""" + _HEADER_DEF + _POINT_DEF,
    "hil_msgs/msg/Estimate": """# Controller internals for the step answering state_seq.
std_msgs/Header header
uint32 state_seq
float64[] disturbance
float64[] predicted_state
float64 solve_time_s
string solver_status
float64 plan_delay_s
""" + _HEADER_DEF,
    "hil_msgs/msg/Event": """# Something worth a line in the report: clamp, watchdog, disturbance onset, fallback.
std_msgs/Header header
string source
string kind
string severity
string detail
""" + _HEADER_DEF,
    "hil_msgs/msg/Status": """# Lifecycle (ready, start, running, finished, aborted, stop) and, from the plant,
# the command in force: applied_command_seq took effect at applied_at_ns.
std_msgs/Header header
string node
string state
uint32 applied_command_seq
uint32 applied_state_seq
int64 applied_at_ns
string detail
""" + _HEADER_DEF,
}


# --------------------------------------------------------------------------------------
# A small XCDR1 little-endian writer/reader for the shapes above.

_ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR_LE
_U32S = struct.Struct("<I")
_STAMP_S = struct.Struct("<II")
_I64S = struct.Struct("<q")
_F64S_ = struct.Struct("<d")


class _Writer:
    """Appends fields; each method that writes a number returns the offset it wrote it at (for _Template)."""

    __slots__ = ("buf",)

    def __init__(self) -> None:
        self.buf = bytearray(_ENCAPSULATION)

    def _align(self, n: int) -> None:
        pad = (-(len(self.buf) - 4)) % n
        if pad:
            self.buf += b"\x00" * pad

    def u32(self, v: int) -> int:
        if not 0 <= v <= 0xFFFFFFFF:
            raise WireError(f"{v} does not fit a uint32 field")
        self._align(4)
        at = len(self.buf)
        self.buf += _U32S.pack(v)
        return at

    def i64(self, v: int) -> int:
        self._align(8)
        at = len(self.buf)
        self.buf += _I64S.pack(v)
        return at

    def f64(self, v: float) -> int:
        self._align(8)
        at = len(self.buf)
        self.buf += _F64S_.pack(v)
        return at

    def string(self, s: str) -> None:
        b = s.encode()
        self.u32(len(b) + 1)
        self.buf += b + b"\x00"

    def strings(self, ss: tuple[str, ...]) -> None:
        self.u32(len(ss))
        for s in ss:
            self.string(s)

    def f64s(self, a: np.ndarray) -> int:
        a = np.ascontiguousarray(a, dtype="<f8")
        self.u32(a.shape[0])
        if a.shape[0]:
            self._align(8)
        at = len(self.buf)
        self.buf += a.tobytes()
        return at

    def f64n(self, a) -> int:
        """A fixed number of float64 (no length on the wire)."""
        self._align(8)
        at = len(self.buf)
        for v in a:
            self.buf += _F64S_.pack(float(v))
        return at

    def stamp(self, stamp_ns: int) -> int:
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        at = self.u32(sec & 0xFFFFFFFF)
        self.u32(nsec)
        return at


class _Reader:
    __slots__ = ("data", "pos")

    def __init__(self, data: bytes) -> None:
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise WireError(f"payload must be bytes, got {type(data).__name__}")
        data = bytes(data)
        if len(data) < 4 or data[:2] != b"\x00\x01":
            raise WireError("not a little-endian CDR payload")
        self.data = data
        self.pos = 4

    def _align(self, n: int) -> None:
        self.pos += (-(self.pos - 4)) % n

    def _take(self, n: int) -> bytes:
        end = self.pos + n
        if end > len(self.data):
            raise WireError(f"payload truncated at byte {self.pos} (needed {n} more)")
        b = self.data[self.pos:end]
        self.pos = end
        return b

    def u32(self) -> int:
        self._align(4)
        return struct.unpack("<I", self._take(4))[0]

    def i64(self) -> int:
        self._align(8)
        return struct.unpack("<q", self._take(8))[0]

    def f64(self) -> float:
        self._align(8)
        return struct.unpack("<d", self._take(8))[0]

    def string(self) -> str:
        n = self.u32()
        if n == 0:
            return ""
        raw = self._take(n)
        if raw[-1:] != b"\x00":
            raise WireError(f"string at byte {self.pos - n} is not NUL-terminated")
        try:
            return raw[:-1].decode()
        except UnicodeDecodeError as exc:
            raise WireError(f"string at byte {self.pos - n} is not UTF-8: {exc.reason}") from None

    def strings(self) -> tuple[str, ...]:
        return tuple(self.string() for _ in range(self.u32()))

    def f64s(self) -> np.ndarray:
        n = self.u32()
        if n == 0:
            return np.zeros(0)
        self._align(8)
        return np.frombuffer(self._take(8 * n), dtype="<f8").astype(np.float64)

    def f64n(self, n: int) -> np.ndarray:
        return np.array([self.f64() for _ in range(n)])

    def stamp(self) -> int:
        sec = self.u32()
        nsec = self.u32()
        return sec * 1_000_000_000 + nsec


# A message's layout: its fields in wire order, (kind, attribute). The strings and the arrays' lengths are
# its shape; the stamp, the integers, the floats and the arrays' values are its numbers.
STAMP, STRING, STRINGS, U32, I64, F64, F64S, F64N = range(8)
_SHAPE_KINDS = (STRING, STRINGS, F64S, F64N)
_NUMBER_KINDS = (STAMP, U32, I64, F64, F64S, F64N)
TEMPLATES_PER_TYPE = 32  # shapes remembered per message type; beyond them every message takes the field-by-field codec


@dataclass(frozen=True)
class _Template:
    """One shape of a message type, encoded once field by field: its bytes, where each number goes (kind,
    attribute, offset, count), the bytes between them, and the shape's strings. A message of the same shape
    encodes to these bytes with its numbers written in; bytes that match them outside the numbers decode
    to the shape's strings and the numbers read in place. The control step runs this per message: a third to
    a fifth of the field-by-field codec's time (bench/lockstep_cpu.py)."""

    data: bytes
    numbers: tuple[tuple[int, str, int, int], ...]
    fixed: tuple[tuple[int, bytes], ...]  # (offset, bytes) of the runs of bytes that are not numbers
    strings: tuple[tuple[str, object], ...]  # (attribute, value) of the shape's strings


class _Layout:
    """The codec of one message type: field by field (``write``, ``read``), or through a _Template."""

    def __init__(self, fields: tuple[tuple[int, str], ...], fixed_counts: dict[str, int] | None = None,
                 optional_tail: int = 0) -> None:
        self.fields = fields
        self.fixed_counts = fixed_counts or {}  # F64N attribute -> how many values it reads
        self.optional_tail = optional_tail  # this many last fields may be missing (older logs): defaults then
        self.shape_fields = tuple((k, a) for k, a in fields if k in _SHAPE_KINDS)
        self.templates: dict[tuple, _Template] = {}
        self.by_size: dict[int, list[_Template]] = {}

    def shape(self, msg) -> tuple | None:
        key = []
        for kind, attr in self.shape_fields:
            v = getattr(msg, attr)
            if kind == STRING:
                key.append(v)
            elif kind == STRINGS:
                key.append(tuple(v))
            else:
                key.append(len(v))
        return tuple(key)

    def write(self, msg) -> tuple[bytes, list[int]]:
        w = _Writer()
        at = []
        for kind, attr in self.fields:
            v = getattr(msg, attr)
            if kind == STAMP:
                at.append(w.stamp(v))
            elif kind == STRING:
                w.string(v)
            elif kind == STRINGS:
                w.strings(v)
            elif kind == U32:
                at.append(w.u32(v))
            elif kind == I64:
                at.append(w.i64(v))
            elif kind == F64:
                at.append(w.f64(v))
            elif kind == F64S:
                at.append(w.f64s(v))
            else:
                at.append(w.f64n(v))
        return bytes(w.buf), at

    def read(self, cls, data: bytes):
        r = _Reader(data)
        values = {}
        for i, (kind, attr) in enumerate(self.fields):
            if i >= len(self.fields) - self.optional_tail and r.pos >= len(r.data):
                break  # an older message without this field: the dataclass's default
            if kind == STAMP:
                values[attr] = r.stamp()
            elif kind == STRING:
                values[attr] = r.string()
            elif kind == STRINGS:
                values[attr] = r.strings()
            elif kind == U32:
                values[attr] = r.u32()
            elif kind == I64:
                values[attr] = r.i64()
            elif kind == F64:
                values[attr] = r.f64()
            elif kind == F64S:
                values[attr] = r.f64s()
            else:
                values[attr] = r.f64n(self.fixed_counts[attr])
        return cls(**values)

    def _learn(self, msg, shape: tuple) -> _Template | None:
        """The template of ``msg``'s shape, made from its field-by-field encoding."""
        if len(self.templates) >= TEMPLATES_PER_TYPE:
            return None
        if any(len(getattr(msg, a)) != n for a, n in self.fixed_counts.items()):
            return None  # a fixed-size field of another size: what it decodes to is the field-by-field codec's call
        data, at = self.write(msg)
        numbers, fixed, start = [], [], 0
        i = 0
        for kind, attr in self.fields:
            if kind not in _NUMBER_KINDS:
                continue
            off = at[i]
            i += 1
            if kind in (F64S, F64N):
                count = len(getattr(msg, attr))
                size = 8 * count
            else:
                count, size = 1, 8
                if kind == U32:
                    size = 4
            numbers.append((kind, attr, off, count))
            if off > start:
                fixed.append((start, data[start:off]))
            start = off + size
        if start < len(data):
            fixed.append((start, data[start:]))
        strings = tuple((attr, tuple(getattr(msg, attr)) if kind == STRINGS else getattr(msg, attr))
                        for kind, attr in self.shape_fields if kind in (STRING, STRINGS))
        t = _Template(data, tuple(numbers), tuple(fixed), strings)
        self.templates[shape] = t
        self.by_size.setdefault(len(data), []).append(t)
        return t

    def encode(self, msg) -> bytes:
        try:
            shape = self.shape(msg)
        except TypeError:  # an array without a length, names that are not a sequence: the field-by-field path says what
            return self.write(msg)[0]
        t = self.templates.get(shape)
        if t is None:
            t = self._learn(msg, shape)
            if t is None:
                return self.write(msg)[0]
            return t.data
        buf = bytearray(t.data)
        for kind, attr, off, count in t.numbers:
            v = getattr(msg, attr)
            if kind == STAMP:
                sec, nsec = divmod(int(v), 1_000_000_000)
                _STAMP_S.pack_into(buf, off, sec & 0xFFFFFFFF, nsec)
            elif kind == U32:
                if not 0 <= v <= 0xFFFFFFFF:
                    raise WireError(f"{v} does not fit a uint32 field")
                _U32S.pack_into(buf, off, v)
            elif kind == I64:
                _I64S.pack_into(buf, off, v)
            elif kind == F64:
                _F64S_.pack_into(buf, off, v)
            else:
                b = np.ascontiguousarray(v, dtype="<f8").tobytes()
                if len(b) != 8 * count:  # not a flat array of that many: the field-by-field path decides
                    return self.write(msg)[0]
                buf[off:off + 8 * count] = b
        return bytes(buf)

    def decode(self, cls, data: bytes):
        for t in self.by_size.get(len(data), ()) if isinstance(data, bytes) else ():
            for at, run in t.fixed:
                if not data.startswith(run, at):
                    break
            else:
                values = dict(t.strings)
                floats = None  # every array of the message, read at once: CDR aligns them to 8 from byte 4
                for kind, attr, off, count in t.numbers:
                    if kind == STAMP:
                        sec, nsec = _STAMP_S.unpack_from(data, off)
                        values[attr] = sec * 1_000_000_000 + nsec
                    elif kind == U32:
                        values[attr] = _U32S.unpack_from(data, off)[0]
                    elif kind == I64:
                        values[attr] = _I64S.unpack_from(data, off)[0]
                    elif kind == F64:
                        values[attr] = _F64S_.unpack_from(data, off)[0]
                    else:
                        if floats is None:
                            floats = np.frombuffer(bytearray(data), "<f8", (len(data) - 4) // 8, 4)
                        values[attr] = floats[(off - 4) // 8:(off - 4) // 8 + count]
                return cls(**values)
        msg = self.read(cls, data)
        if isinstance(data, bytes):
            shape = self.shape(msg)
            if shape not in self.templates:
                t = self._learn(msg, shape)
                if t is not None and t.data != data:  # not the canonical encoding: its shape never matches
                    self.by_size[len(t.data)].remove(t)
                    del self.templates[shape]
        return msg


class _Coded:
    """Encoding and decoding through the class's _Layout."""

    LAYOUT: ClassVar[_Layout]

    def encode(self) -> bytes:
        return self.LAYOUT.encode(self)

    @classmethod
    def decode(cls, data: bytes):
        return cls.LAYOUT.decode(cls, data)


# --------------------------------------------------------------------------------------
# Messages. Each knows its schema name and its layout (the fields in wire order).

_HEADER = ((STAMP, "stamp_ns"), (STRING, "frame_id"))


@dataclass
class JointState(_Coded):
    SCHEMA: ClassVar[str] = "sensor_msgs/msg/JointState"
    LAYOUT: ClassVar[_Layout] = _Layout((*_HEADER, (STRINGS, "name"), (F64S, "position"), (F64S, "velocity"),
                                         (F64S, "effort")))
    stamp_ns: int
    name: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    frame_id: str = ""


@dataclass
class TorqueCommand(_Coded):
    SCHEMA: ClassVar[str] = "hil_msgs/msg/TorqueCommand"
    LAYOUT: ClassVar[_Layout] = _Layout((*_HEADER, (U32, "state_seq"), (F64S, "effort")))
    stamp_ns: int
    state_seq: int
    effort: np.ndarray
    frame_id: str = ""


@dataclass
class Reference(_Coded):
    SCHEMA: ClassVar[str] = "hil_msgs/msg/Reference"
    LAYOUT: ClassVar[_Layout] = _Layout((*_HEADER, (U32, "state_seq"), (F64S, "position"), (F64S, "velocity"),
                                         (F64S, "acceleration"), (F64N, "ee_position")), {"ee_position": 3})
    stamp_ns: int
    state_seq: int
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    ee_position: np.ndarray  # (3,)
    frame_id: str = ""


@dataclass
class Estimate(_Coded):
    SCHEMA: ClassVar[str] = "hil_msgs/msg/Estimate"
    # logs from before plan_delay_s end at solver_status: 0 then
    LAYOUT: ClassVar[_Layout] = _Layout((*_HEADER, (U32, "state_seq"), (F64S, "disturbance"),
                                         (F64S, "predicted_state"), (F64, "solve_time_s"), (STRING, "solver_status"),
                                         (F64, "plan_delay_s")), optional_tail=1)
    stamp_ns: int
    state_seq: int
    disturbance: np.ndarray
    predicted_state: np.ndarray
    solve_time_s: float = 0.0
    solver_status: str = ""
    frame_id: str = ""
    plan_delay_s: float = 0.0  # the state->torque latency the step planned for (a latency-aware controller)


@dataclass
class Event(_Coded):
    SCHEMA: ClassVar[str] = "hil_msgs/msg/Event"
    LAYOUT: ClassVar[_Layout] = _Layout((*_HEADER, (STRING, "source"), (STRING, "kind"), (STRING, "severity"),
                                         (STRING, "detail")))
    stamp_ns: int
    source: str
    kind: str
    severity: str = "info"  # info | warn | error
    detail: str = ""
    frame_id: str = ""


@dataclass
class Status(_Coded):
    SCHEMA: ClassVar[str] = "hil_msgs/msg/Status"
    LAYOUT: ClassVar[_Layout] = _Layout((*_HEADER, (STRING, "node"), (STRING, "state"), (U32, "applied_command_seq"),
                                         (U32, "applied_state_seq"), (I64, "applied_at_ns"), (STRING, "detail")))
    stamp_ns: int
    node: str
    state: str
    applied_command_seq: int = 0
    applied_state_seq: int = 0
    applied_at_ns: int = 0
    detail: str = ""
    frame_id: str = ""


Message = JointState | TorqueCommand | Reference | Estimate | Event | Status

# Which message type travels on which channel.
CHANNEL_TYPES: dict[str, type] = {
    STATE: JointState,
    STATE_RAW: JointState,
    COMMAND: TorqueCommand,
    REFERENCE: Reference,
    ESTIMATE: Estimate,
    EVENT: Event,
    STATUS: Status,
}


def decode(channel: str, data: bytes) -> Message:
    try:
        return CHANNEL_TYPES[channel].decode(bytes(data))
    except (struct.error, UnicodeDecodeError, ValueError) as exc:
        raise WireError(f"{channel}: {exc}") from exc

