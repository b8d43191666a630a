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
generic encoder and decoder.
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
COMMAND = "command"
REFERENCE = "reference"
ESTIMATE = "estimate"
EVENT = "event"
STATUS = "status"
CHANNELS = (STATE, STATE_RAW, COMMAND, REFERENCE, ESTIMATE, EVENT, STATUS)
# Not a channel of the log: a batch of records, each exactly as it would have been put on its own channel
# (payload and signed attachment), for the recorder only (pack_records; docs/wire.md, "Records in batches")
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


class _Writer:
    __slots__ = ("buf",)

    def __init__(self) -> None:
        self.buf = bytearray(_ENCAPSULATION)

    def _align(self, n: int) -> None:
        pad = (-(len(self.buf) - 4)) % n
        if pad:
            self.buf += b"\x00" * pad

    def u32(self, v: int) -> None:
        if not 0 <= v <= 0xFFFFFFFF:
            raise WireError(f"{v} does not fit a uint32 field")
        self._align(4)
        self.buf += struct.pack("<I", v)

    def i64(self, v: int) -> None:
        self._align(8)
        self.buf += struct.pack("<q", v)

    def f64(self, v: float) -> None:
        self._align(8)
        self.buf += struct.pack("<d", v)

    def string(self, s: str) -> None:
        b = s.encode()
        self.u32(len(b) + 1)
        self.buf += b + b"\x00"

    def strings(self, ss: tuple[str, ...]) -> None:
        self.u32(len(ss))
        for s in ss:
            self.string(s)

    def f64s(self, a: np.ndarray) -> None:
        a = np.ascontiguousarray(a, dtype="<f8")
        self.u32(a.shape[0])
        if a.shape[0]:
            self._align(8)
            self.buf += a.tobytes()

    def header(self, stamp_ns: int, frame_id: str) -> None:
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        self.u32(sec & 0xFFFFFFFF)
        self.u32(nsec)
        self.string(frame_id)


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

    def header(self) -> tuple[int, str]:
        sec = self.u32()
        nsec = self.u32()
        return sec * 1_000_000_000 + nsec, self.string()


# --------------------------------------------------------------------------------------
# Messages. Each knows its schema name and how to encode/decode itself.


@dataclass
class JointState:
    SCHEMA: ClassVar[str] = "sensor_msgs/msg/JointState"
    stamp_ns: int
    name: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    frame_id: str = ""

    def encode(self) -> bytes:
        w = _Writer()
        w.header(self.stamp_ns, self.frame_id)
        w.strings(self.name)
        w.f64s(self.position)
        w.f64s(self.velocity)
        w.f64s(self.effort)
        return bytes(w.buf)

    @classmethod
    def decode(cls, data: bytes) -> "JointState":
        r = _Reader(data)
        stamp, frame = r.header()
        return cls(stamp, r.strings(), r.f64s(), r.f64s(), r.f64s(), frame)


@dataclass
class TorqueCommand:
    SCHEMA: ClassVar[str] = "hil_msgs/msg/TorqueCommand"
    stamp_ns: int
    state_seq: int
    effort: np.ndarray
    frame_id: str = ""

    def encode(self) -> bytes:
        w = _Writer()
        w.header(self.stamp_ns, self.frame_id)
        w.u32(self.state_seq)
        w.f64s(self.effort)
        return bytes(w.buf)

    @classmethod
    def decode(cls, data: bytes) -> "TorqueCommand":
        r = _Reader(data)
        stamp, frame = r.header()
        return cls(stamp, r.u32(), r.f64s(), frame)


@dataclass
class Reference:
    SCHEMA: ClassVar[str] = "hil_msgs/msg/Reference"
    stamp_ns: int
    state_seq: int
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    ee_position: np.ndarray  # (3,)
    frame_id: str = ""

    def encode(self) -> bytes:
        w = _Writer()
        w.header(self.stamp_ns, self.frame_id)
        w.u32(self.state_seq)
        w.f64s(self.position)
        w.f64s(self.velocity)
        w.f64s(self.acceleration)
        for v in self.ee_position:
            w.f64(float(v))
        return bytes(w.buf)

    @classmethod
    def decode(cls, data: bytes) -> "Reference":
        r = _Reader(data)
        stamp, frame = r.header()
        seq = r.u32()
        q, dq, ddq = r.f64s(), r.f64s(), r.f64s()
        ee = np.array([r.f64(), r.f64(), r.f64()])
        return cls(stamp, seq, q, dq, ddq, ee, frame)


@dataclass
class Estimate:
    SCHEMA: ClassVar[str] = "hil_msgs/msg/Estimate"
    stamp_ns: int
    state_seq: int
    disturbance: np.ndarray
    predicted_state: np.ndarray
    solve_time_s: float = 0.0
    solver_status: str = ""
    frame_id: str = ""
    plan_delay_s: float = 0.0  # the state->torque latency the step planned for (a latency-aware controller)

    def encode(self) -> bytes:
        w = _Writer()
        w.header(self.stamp_ns, self.frame_id)
        w.u32(self.state_seq)
        w.f64s(self.disturbance)
        w.f64s(self.predicted_state)
        w.f64(self.solve_time_s)
        w.string(self.solver_status)
        w.f64(self.plan_delay_s)
        return bytes(w.buf)

    @classmethod
    def decode(cls, data: bytes) -> "Estimate":
        r = _Reader(data)
        stamp, frame = r.header()
        est = cls(stamp, r.u32(), r.f64s(), r.f64s(), r.f64(), r.string(), frame)
        if r.pos < len(r.data):  # logs from before plan_delay_s end at solver_status: 0 then
            est.plan_delay_s = r.f64()
        return est


@dataclass
class Event:
    SCHEMA: ClassVar[str] = "hil_msgs/msg/Event"
    stamp_ns: int
    source: str
    kind: str
    severity: str = "info"  # info | warn | error
    detail: str = ""
    frame_id: str = ""

    def encode(self) -> bytes:
        w = _Writer()
        w.header(self.stamp_ns, self.frame_id)
        for s in (self.source, self.kind, self.severity, self.detail):
            w.string(s)
        return bytes(w.buf)

    @classmethod
    def decode(cls, data: bytes) -> "Event":
        r = _Reader(data)
        stamp, frame = r.header()
        return cls(stamp, r.string(), r.string(), r.string(), r.string(), frame)


@dataclass
class Status:
    SCHEMA: ClassVar[str] = "hil_msgs/msg/Status"
    stamp_ns: int
    node: str
    state: str
    applied_command_seq: int = 0
    applied_state_seq: int = 0
    applied_at_ns: int = 0
    detail: str = ""
    frame_id: str = ""

    def encode(self) -> bytes:
        w = _Writer()
        w.header(self.stamp_ns, self.frame_id)
        w.string(self.node)
        w.string(self.state)
        w.u32(self.applied_command_seq)
        w.u32(self.applied_state_seq)
        w.i64(self.applied_at_ns)
        w.string(self.detail)
        return bytes(w.buf)

    @classmethod
    def decode(cls, data: bytes) -> "Status":
        r = _Reader(data)
        stamp, frame = r.header()
        return cls(stamp, r.string(), r.string(), r.u32(), r.u32(), r.i64(), r.string(), frame)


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

