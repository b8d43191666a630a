"""``hil replay``: put a logged run back on Zenoh, as it happened or faster.

Every message of the log's wire channels but the runner's start and stop is published again, in log-time
order, with its original bytes and its original sequence number as the 8-byte
attachment (``wire.seq_attachment``), on ``NS/<channel>`` (the log's own
namespace unless ``ns`` is given). Timing follows the log's ``log_time``
deltas (the recorder's receive clock) divided by ``speed``; ``speed <= 0``
publishes as fast as the link takes them. A subscriber therefore sees the
same samples a live tap saw, in the same order.

Transport: by default the replayer listens on ``tcp/127.0.0.1:PORT`` (peer
mode, as the runner does) and consumers connect to it; ``zenoh_config``
replaces that, e.g. to publish through a ``zenohd`` router. Before the first
message it waits (``wait_s``) until every channel's publisher has a matching
subscriber, so a consumer started just before the replay misses nothing.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import zenoh
from mcap.reader import SeekingReader

from harness.contract import vocabulary as vocab
from harness.contract import wire
from harness.contract.errors import ConfigError, LogError, RunError
from harness.log.reader import namespace_of, read_log, summary_channels
from harness.transport.session import free_port, open_session


@dataclass
class ReplayStats:
    messages: int
    per_channel: dict[str, int]
    skipped_topics: dict[str, int]
    log_span_s: float
    wall_s: float
    lateness_ms: np.ndarray = field(repr=False)  # per message: publish time - target time
    matched: bool = True  # every publisher had a subscriber before the first message

    def __str__(self) -> str:
        late = self.lateness_ms
        lines = [f"replayed {self.messages} messages ({', '.join(f'{k} {n}' for k, n in sorted(self.per_channel.items()))})",
                 f"  log span {self.log_span_s:.3f} s, wall time {self.wall_s:.3f} s"]
        if late.size:
            lines.append(f"  lateness vs the log's timing: p50 {np.percentile(late, 50):.3f} ms, "
                         f"p99 {np.percentile(late, 99):.3f} ms, max {late.max():.3f} ms")
        if self.skipped_topics:
            lines.append(f"  not replayed (not wire channels): {self.skipped_topics}")
        if not self.matched:
            lines.append("  warning: started without a subscriber on every channel")
        return "\n".join(lines)


def _publishers(session: zenoh.Session, ns: str, channels: set[str]) -> dict[str, zenoh.Publisher]:
    return {c: session.declare_publisher(wire.key(ns, c), congestion_control=zenoh.CongestionControl.BLOCK, express=True)
            for c in sorted(channels)}


def _wait_matching(pubs: dict[str, zenoh.Publisher], wait_s: float) -> bool:
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        if all(p.matching_status.matching for p in pubs.values()):
            return True
        time.sleep(0.01)
    return all(p.matching_status.matching for p in pubs.values())


def _from_runner(data: bytes) -> bool:
    try:
        return wire.Status.decode(bytes(data)).node == vocab.RUNNER
    except wire.WireError:
        return False


def replay_log(path: str | Path, *, speed: float = 1.0, ns: str | None = None, port: int | None = None,
               zenoh_config: str | None = None, wait_s: float = 10.0,
               say: Callable[[str], None] = lambda s: None,
               tap: Callable[[str, bytes, int, int], None] | None = None) -> ReplayStats:
    """``tap(channel, payload, seq, time_ns)``: called with each message as it is put (``hil replay --live``
    hands a live view's ``feed``, which never blocks)."""
    path = Path(path)
    read_log(path, ns)  # the same diagnosis as hil check and hil info: a damaged log is refused before anything is put
    with open(path, "rb") as f:
        reader = SeekingReader(f, validate_crcs=True)
        infos = summary_channels(reader, path, "no summary section; run hil recover first")
        routes = {c.id: c.channel for c in infos if c.channel is not None}  # channel id -> wire channel suffix
        skipped = {c.topic: 0 for c in infos if c.channel is None}
        ns = namespace_of(path, infos, ns, "--ns")
        if ns is None:
            raise LogError(f"{path}: holds no wire channels to replay")
        if port is None and not zenoh_config:
            port = free_port()
        try:
            session = open_session(port, hub=True, config_file=zenoh_config)
        except ConfigError:
            raise
        except Exception as exc:  # zenoh's own error, e.g. the port is taken (by a live run?)
            raise RunError(f"replay: cannot listen on tcp/127.0.0.1:{port}: {exc}") from None
        try:
            pubs = _publishers(session, ns, set(routes.values()))
            where = zenoh_config or f"tcp/127.0.0.1:{port}"
            say(f"replaying {path} on {where} under {ns}/ at speed {speed:g}; waiting up to {wait_s:g} s for subscribers ...")
            matched = _wait_matching(pubs, wait_s) if wait_s > 0 else False
            counts: dict[str, int] = {}
            late: list[float] = []
            first_log: int | None = None
            last_log = 0
            t0 = time.monotonic_ns()
            for _schema, channel, msg in reader.iter_messages(log_time_order=True):
                suffix = routes.get(msg.channel_id)
                if suffix is None or (suffix == wire.STATUS and _from_runner(msg.data)):
                    # a runner's start or stop is a command to live processes, not a record to show again
                    skipped[channel.topic] = skipped.get(channel.topic, 0) + 1
                    continue
                if first_log is None:
                    first_log = msg.log_time
                last_log = msg.log_time
                target = t0 + ((msg.log_time - first_log) / speed if speed > 0 else 0)
                wait = (target - time.monotonic_ns()) / 1e9
                if wait > 0:
                    time.sleep(wait)
                pubs[suffix].put(bytes(msg.data), attachment=wire.seq_attachment(msg.sequence))
                if tap is not None:
                    tap(suffix, bytes(msg.data), msg.sequence, time.time_ns())
                late.append((time.monotonic_ns() - target) / 1e6)
                counts[suffix] = counts.get(suffix, 0) + 1
            wall = (time.monotonic_ns() - t0) / 1e9
            time.sleep(0.2)  # let the last samples leave before the session closes
        finally:
            session.close()
    span = (last_log - first_log) / 1e9 if first_log is not None else 0.0
    return ReplayStats(sum(counts.values()), counts, {k: v for k, v in skipped.items()}, span, wall,
                       np.asarray(late), matched)
