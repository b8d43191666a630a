"""The MCAP recorder: a tap on ``NS/**`` that writes the wire bytes unchanged.

One ``Recorder`` per run. It subscribes to every key under the namespace on a
Zenoh session the caller owns and writes each sample's CDR payload, as it came
off the wire, into an MCAP file with the ``ros2`` profile: ``ros2msg`` schemas
from ``wire.SCHEMAS``, ``cdr`` message encoding, zstd chunks. That is what
Foxglove and the ROS 2 MCAP storage plugin expect, so a run log opens in them.

Per message:

- topic        = ``"/" + key`` (``/hil/arm/state``), the ROS 2 convention of a
                 leading slash, so the topic still names the Zenoh key;
- sequence     = the seq from the 8-byte Zenoh attachment (0 when a sample has
                 none; counted in ``RecordSummary.no_seq``);
- publish_time = the ``std_msgs/Header`` stamp of the payload (every wire type
                 starts with one), read from bytes 4..12 without decoding the rest;
- log_time     = ``time.time_ns()`` when the sample reached the Zenoh callback.

Keys under ``NS`` that are not wire channels are *skipped*, counted per key
(``RecordSummary.skipped``), warned about once per key, and listed in the
``recorder`` metadata written at close. Recording them as schemaless channels
would break the ``ros2`` profile (every channel has a ros2msg schema and cdr
encoding) and with it ROS 2 tooling; a key outside the contract is a bug in
some process, and the summary makes it visible.

Threading: the Zenoh callback only timestamps the sample, copies its bytes and
puts a tuple on a queue; a writer thread owns the ``mcap.writer.Writer``
(which is not thread-safe) and does all parsing, compression and I/O.
``add_metadata``/``add_attachment`` go through the same queue, so records
appear in the file in the order they were asked for.

Crash safety: the writer thread calls ``Writer.flush()`` at least every
``chunk_interval_s`` (see ``_WriterThread``), so a recorder killed with
SIGKILL leaves a file whose complete chunks hold all but the last
``chunk_interval_s`` of data; ``harness.log.recover`` turns it into a valid log.
"""

from __future__ import annotations

import logging
import queue
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import zenoh
from mcap.writer import CompressionType, Writer
from mcap.writer import __version__ as MCAP_VERSION

from harness.contract import auth, wire
from harness.contract.errors import RecorderError
from harness.log.seal import CHUNK_BYTES

log = logging.getLogger(__name__)

PROFILE = "ros2"
MESSAGE_ENCODING = "cdr"
SCHEMA_ENCODING = "ros2msg"
LIBRARY = f"hil-harness recorder; mcap-python/{MCAP_VERSION}"

_U32 = 0xFFFFFFFF
_STAMP = struct.Struct("<II")  # std_msgs/Header stamp: sec, nanosec right after the 4-byte encapsulation


def topic_for(key_expr: str) -> str:
    """The MCAP topic of a Zenoh key: a leading slash, as ROS 2 names topics."""
    return "/" + key_expr.lstrip("/")


def header_stamp_ns(payload: bytes) -> int | None:
    """The header stamp of a wire payload, without decoding the rest (None if too short)."""
    if len(payload) < 12:
        return None
    sec, nsec = _STAMP.unpack_from(payload, 4)
    return sec * 1_000_000_000 + nsec



@dataclass
class RecordSummary:
    path: Path
    counts: dict[str, int]  # channel suffix -> messages written
    skipped: dict[str, int] = field(default_factory=dict)  # non-wire key -> samples not recorded
    no_seq: int = 0  # samples without an 8-byte seq attachment (recorded with sequence 0)
    late: int = 0  # samples that arrived after close() began (not recorded)
    metadata: int = 0
    attachments: int = 0
    flushes: int = 0
    first_log_time_ns: int = 0
    last_log_time_ns: int = 0
    bytes: int = 0

    @property
    def messages(self) -> int:
        return sum(self.counts.values())


# Queue items. Samples are plain tuples (built in the Zenoh callback, so cheap);
# control items are these small classes.
@dataclass
class _Meta:
    name: str
    data: dict[str, str]


@dataclass
class _Attach:
    name: str
    data: bytes
    media_type: str
    log_time: int


class _Stop:
    pass


_STOP = _Stop()


class Recorder:
    """Record every sample under ``ns`` on ``session`` into the MCAP file at ``path``.

    ``metadata`` and ``attachments`` are written at ``start()``, before any
    message; more can be added with ``add_metadata``/``add_attachment`` until
    ``close()`` (e.g. the metrics, once the run is scored). ``close()`` stops
    the subscription, writes everything received so far and the MCAP summary,
    and returns a ``RecordSummary``; it is idempotent. The session stays
    open: it belongs to the caller. Also a context manager (start/close).
    """

    def __init__(
        self,
        path: str | Path,
        session: zenoh.Session,
        ns: str = wire.DEFAULT_NAMESPACE,
        *,
        metadata: dict[str, dict[str, str]] | None = None,
        attachments: list[tuple[str, bytes, str]] | None = None,
        chunk_interval_s: float = 0.5,
        chunk_size: int = CHUNK_BYTES,
        key: bytes | None = None,
        heard_live: tuple[str, ...] | None = None,
        tap: Callable[[str, bytes, int, int], None] | None = None,
    ) -> None:
        """``heard_live``: subscribe to these channels and to the batches of records (``wire.RECORDS``) only,
        not to the whole namespace (lockstep: the run's processes send every other record in batches).
        ``tap(channel, payload, seq, log_time_ns)``: called on the writer's thread with each message once it is
        written (authentic, a batch's records one by one), e.g. ``LiveView.feed``; it must not block."""
        if chunk_interval_s <= 0:
            raise ValueError(f"chunk_interval_s must be > 0, got {chunk_interval_s}")
        self.path = Path(path)
        self.ns = ns.strip("/")
        self.key = key  # the run key: samples that do not verify are counted, not recorded
        self.heard_live = heard_live
        self.tap = tap
        self._session = session
        self._initial_meta = [_Meta(n, _check_meta(n, d)) for n, d in (metadata or {}).items()]
        self._initial_att = [_Attach(n, bytes(d), mt, 0) for n, d, mt in (attachments or [])]
        self._interval_s = chunk_interval_s
        self._chunk_size = chunk_size
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._closed = False  # set under _lock; the callback checks it under _lock
        self._late = 0
        self._refused: dict[str, int] = {}  # key -> samples refused in the callback (counted with the writer's)
        self._last_rx_ns = 0
        self._started = False
        self._subscribers: list = []
        self._thread: _WriterThread | None = None
        self._summary: RecordSummary | None = None

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> "Recorder":
        if self._started:
            raise RuntimeError("Recorder.start() called twice")
        self._started = True
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            stream = open(self.path, "wb")
        except OSError as exc:
            raise RecorderError(f"cannot open {self.path} for writing: {exc}") from exc
        self._thread = _WriterThread(self, stream)
        # Header, metadata and attachments go out (and to the OS) before the first
        # sample, so even a recorder killed at once leaves the run's context behind.
        self._thread.begin(self._initial_meta, self._initial_att)
        self._thread.start()
        if self.heard_live is None:
            self._subscribers = [self._session.declare_subscriber(f"{self.ns}/**", self._on_sample)]
        else:
            self._subscribers = [self._session.declare_subscriber(wire.key(self.ns, c), self._on_sample)
                                 for c in (*self.heard_live, wire.RECORDS)]
        return self

    def close(self) -> RecordSummary:
        """Stop recording, write everything received and the summary; safe to call again."""
        if self._summary is not None:
            return self._summary
        if not self._started:
            raise RuntimeError("Recorder.close() before start()")
        for sub in self._subscribers:
            try:
                sub.undeclare()
            except Exception:  # the caller may have closed the session first; nothing more arrives then
                pass
        self._subscribers = []
        with self._lock:
            # Under the lock, so every sample a callback already queued sits before the stop mark.
            self._closed = True
            self._queue.put(_STOP)
        assert self._thread is not None
        self._thread.join()
        if self._thread.error is not None:
            raise RecorderError(f"recording {self.path} failed: {self._thread.error}; the run was stopped (nothing "
                                "moves without a log) and what was written up to then is in the file") from None
        self._summary = self._thread.summary(self._late)
        return self._summary

    def __enter__(self) -> "Recorder":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ additions

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Add an MCAP metadata record (string -> string); usable until close()."""
        self._put_control(_Meta(name, _check_meta(name, data)))

    def add_attachment(self, name: str, data: bytes, media_type: str = "application/octet-stream") -> None:
        self._put_control(_Attach(name, bytes(data), media_type, time.time_ns()))

    def _put_control(self, item: object) -> None:
        with self._lock:
            if self._closed or not self._started:
                raise RuntimeError("the recorder is not running (add metadata/attachments between start() and close())")
            self._queue.put(item)

    # ------------------------------------------------------------------ progress

    @property
    def error(self) -> BaseException | None:
        """Why the writer stopped writing (disk full, I/O error), while the run may still be going."""
        return self._thread.error if self._thread is not None else None

    @property
    def last_receive_ns(self) -> int:
        """time.time_ns() of the newest sample received (0 before the first)."""
        return self._last_rx_ns

    def wait_idle(self, quiet_s: float = 0.2, timeout_s: float = 5.0) -> bool:
        """Wait until no sample has arrived for ``quiet_s`` (True) or ``timeout_s`` passed (False).

        Call before ``close()`` once the publishers are done, so in-flight samples land.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            idle_s = (time.time_ns() - self._last_rx_ns) / 1e9
            if idle_s >= quiet_s:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(min(quiet_s - idle_s, 0.05) + 0.001)

    # ------------------------------------------------------------------ hot path

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # Runs on a Zenoh thread: copy, stamp, enqueue; everything else is the writer's.
        t = time.time_ns()
        if sample.kind != zenoh.SampleKind.PUT:
            return
        att = sample.attachment.to_bytes() if sample.attachment is not None else None
        if self.key is not None and not auth.plausible(att):
            # a stranger's, by its attachment alone: counted, its payload never copied, queued or sized; and it
            # does not count as the wire's life (a flood cannot hide a hung run from the silence rule)
            key_expr = str(sample.key_expr)
            with self._lock:
                if not self._closed:
                    self._refused[key_expr] = self._refused.get(key_expr, 0) + 1
            return
        item = (t, str(sample.key_expr), sample.payload.to_bytes(), att)
        with self._lock:
            if self._closed:
                self._late += 1
                return
            self._queue.put(item)
        self._last_rx_ns = t


def _check_meta(name: str, data: dict[str, str]) -> dict[str, str]:
    if not isinstance(name, str):
        raise TypeError(f"metadata name must be a str, got {type(name).__name__}")
    bad = [k for k, v in data.items() if not isinstance(k, str) or not isinstance(v, str)]
    if bad:
        raise TypeError(f"metadata {name!r}: keys and values must be str (e.g. json.dumps the rest); bad keys: {bad}")
    return dict(data)


class _WriterThread(threading.Thread):
    """Owns the MCAP Writer; drains the queue; closes a chunk at least every interval.

    Why ``Writer.flush()``: mcap-python only closes a chunk when it grows past
    ``chunk_size`` (size-based), and keeps the open chunk in memory, so a killed
    process would lose everything since the last full chunk (minutes of data at
    our rates). ``Writer.flush()`` (public in the mcap we pin, 1.6.0)
    finalizes the open chunk with its message indexes, writes it and calls the
    stream's ``flush()``, i.e. hands the bytes to the OS (no fsync: surviving a
    killed process needs the page cache, not the disk). Its docs leave *when* to
    the caller, so this thread is the clock: it waits on the queue with a timeout
    no later than the next deadline and flushes when the deadline passes and
    something was written since the last flush. Chunks are therefore time-based
    (<= interval of data each) and the size limit only matters for bursts.
    """

    def __init__(self, rec: Recorder, stream) -> None:
        super().__init__(name=f"recorder:{rec.path.name}", daemon=True)
        self.rec = rec
        self.stream = stream
        self.writer = Writer(stream, chunk_size=rec._chunk_size, compression=CompressionType.ZSTD)
        self.error: BaseException | None = None
        self.schema_ids: dict[str, int] = {}
        self.channels: dict[str, tuple[int, str] | None] = {}  # key -> (channel id, suffix) or None if skipped
        self.counts: dict[str, int] = {}
        self.skipped: dict[str, int] = {}
        self.unauthenticated: dict[str, int] = {}
        self.no_seq = 0
        self.batches = 0
        self.records_key = wire.key(rec.ns, wire.RECORDS)
        self.n_meta = 0
        self.n_att = 0
        self.flushes = 0
        self.first_t = 0
        self.last_t = 0
        self.dirty = False

    def begin(self, meta: list[_Meta], atts: list[_Attach]) -> None:
        self.writer.start(profile=PROFILE, library=LIBRARY)
        now = time.time_ns()
        for m in meta:
            self._control(m)
        for a in atts:
            self._control(_Attach(a.name, a.data, a.media_type, now))
        self.writer.flush()

    def run(self) -> None:
        q = self.rec._queue
        interval_ns = int(self.rec._interval_s * 1e9)
        deadline = time.monotonic_ns() + interval_ns
        stopping = False
        try:
            while not stopping:
                timeout = max(0.0, (deadline - time.monotonic_ns()) / 1e9)
                try:
                    item = q.get(timeout=timeout)
                except queue.Empty:
                    item = None
                # Drain what is already queued without blocking, but never past the deadline.
                while item is not None:
                    if type(item) is tuple:
                        self._sample(*item)
                    elif item is _STOP:
                        stopping = True
                        break
                    else:
                        self._control(item)
                    if time.monotonic_ns() >= deadline:
                        break
                    try:
                        item = q.get_nowait()
                    except queue.Empty:
                        item = None
                if time.monotonic_ns() >= deadline:
                    if self.dirty:
                        self.writer.flush()
                        self.flushes += 1
                        self.dirty = False
                    deadline = time.monotonic_ns() + interval_ns
            self._finish()
        except BaseException as exc:  # reported by close(); keep the process alive
            self.error = exc
            log.error("recorder %s: %s", self.rec.path, exc)
            self.rec._closed = True  # stop queueing samples nobody will write
            try:
                self.stream.close()
            except Exception:
                pass

    def _finish(self) -> None:
        with self.rec._lock:  # closed: the callback adds no more
            for k, n in self.rec._refused.items():
                self.unauthenticated[k] = self.unauthenticated.get(k, 0) + n
        extra = {
            "namespace": self.rec.ns,
            "samples_skipped": str(sum(self.skipped.values())),
            "skipped_keys": ",".join(f"{k}={n}" for k, n in sorted(self.skipped.items())),
            "samples_without_seq": str(self.no_seq),
            "samples_unauthenticated": str(sum(self.unauthenticated.values())),
            "unauthenticated_keys": ",".join(f"{k}={n}" for k, n in sorted(self.unauthenticated.items())),
            "chunk_interval_s": str(self.rec._interval_s),
            "record_batches": str(self.batches),
        }
        self._control(_Meta("recorder", extra))
        self.writer.finish()
        self.stream.flush()
        self.stream.close()

    def _sample(self, log_time: int, key_expr: str, payload: bytes, att: bytes | None) -> None:
        if key_expr == self.records_key:
            self._records(log_time, payload, att)
            return
        ch = self._channel(key_expr)
        if ch is None:
            return
        if self.rec.key is not None and auth.verify(self.rec.key, key_expr, payload, att) is None:
            # a forged or replayed sample is evidence, not data: counted here, and the check fails on it
            self.unauthenticated[key_expr] = self.unauthenticated.get(key_expr, 0) + 1
            return
        self._write(ch, log_time, payload, wire.seq_from_attachment(att))

    def _channel(self, key_expr: str) -> tuple[int, str] | None:
        """The MCAP channel of a wire key (registered on first use); None, counted as skipped, for any other."""
        ch = self.channels.get(key_expr, False)
        if ch is False:
            ch = self._register(key_expr)
        if ch is None:
            self.skipped[key_expr] = self.skipped.get(key_expr, 0) + 1
        return ch

    def _write(self, ch: tuple[int, str], log_time: int, payload: bytes, seq: int | None) -> None:
        channel_id, suffix = ch
        if seq is None:
            self.no_seq += 1
            seq = 0
        stamp = header_stamp_ns(payload)
        self.writer.add_message(
            channel_id,
            log_time=log_time,
            data=payload,
            publish_time=log_time if stamp is None else stamp,
            sequence=seq & _U32,  # MCAP's sequence is u32; 2^32 states at 1 kHz is 49 days
        )
        self.counts[suffix] += 1
        if self.rec.tap is not None:
            self.rec.tap(suffix, payload, seq, log_time)
        if not self.first_t:
            self.first_t = log_time
        self.last_t = max(self.last_t, log_time)
        self.dirty = True

    def _records(self, log_time: int, payload: bytes, att: bytes | None) -> None:
        """A batch: its MAC covers its records, each written to its channel at the batch's arrival time with the
        sequence number it carries; an empty record is a sample its sender refused as not authentic, counted as
        if heard here. A batch that is forged or malformed is counted and dropped whole."""
        key_expr = self.records_key
        if self.rec.key is not None and auth.verify(self.rec.key, key_expr, payload, att) is None:
            self.unauthenticated[key_expr] = self.unauthenticated.get(key_expr, 0) + 1
            return
        try:
            records = wire.unpack_records(payload)
        except wire.WireError as exc:
            log.warning("recorder: dropped a batch of records: %s", exc)
            self.skipped[key_expr] = self.skipped.get(key_expr, 0) + 1
            return
        self.batches += 1
        ns = self.rec.ns + "/"
        for channel, data, rec_att in records:
            key_expr = ns + channel
            ch = self._channel(key_expr)  # a wire channel: unpack_records refuses any other name
            if ch is None:
                continue
            if rec_att:
                self._write(ch, log_time, data, wire.seq_from_attachment(rec_att))
            else:
                self.unauthenticated[key_expr] = self.unauthenticated.get(key_expr, 0) + 1

    def _register(self, key_expr: str) -> tuple[int, str] | None:
        suffix = wire.channel_of(self.rec.ns, key_expr)
        if suffix is None:
            log.warning("recorder: %s is not a wire channel under %s/; not recorded", key_expr, self.rec.ns)
            self.channels[key_expr] = None
            return None
        schema_name = wire.CHANNEL_TYPES[suffix].SCHEMA
        sid = self.schema_ids.get(schema_name)
        if sid is None:
            sid = self.writer.register_schema(schema_name, SCHEMA_ENCODING, wire.SCHEMAS[schema_name].encode())
            self.schema_ids[schema_name] = sid
        cid = self.writer.register_channel(topic_for(key_expr), MESSAGE_ENCODING, sid, {"zenoh_key": key_expr})
        self.channels[key_expr] = (cid, suffix)
        self.counts.setdefault(suffix, 0)
        return cid, suffix

    def _control(self, item: object) -> None:
        if isinstance(item, _Meta):
            self.writer.add_metadata(item.name, item.data)
            self.n_meta += 1
        elif isinstance(item, _Attach):
            self.writer.add_attachment(create_time=item.log_time, log_time=item.log_time, name=item.name,
                                       media_type=item.media_type, data=item.data)
            self.n_att += 1
        self.dirty = True

    def summary(self, late: int) -> RecordSummary:
        try:
            size = self.rec.path.stat().st_size
        except OSError:
            size = 0
        return RecordSummary(
            path=self.rec.path,
            counts=dict(self.counts),
            skipped=dict(self.skipped),
            no_seq=self.no_seq,
            late=late,
            metadata=self.n_meta,
            attachments=self.n_att,
            flushes=self.flushes,
            first_log_time_ns=self.first_t,
            last_log_time_ns=self.last_t,
            bytes=size,
        )
