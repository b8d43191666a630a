"""What every process of a run does on the wire: publish with sequence numbers,
announce itself, wait for the runner's start, and hear the stop.

Plant, controller and bridge processes are built on this; the runner is the
other side of the handshake (``harness.run.runner``).
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import os
import queue
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Callable

import zenoh

from harness.contract import auth, wire
from harness.contract import vocabulary as vocab
from harness.contract.errors import ConfigError, HilError, exit_status
from harness.contract.scenario import RobotOf, load_scenario
from harness.transport.inbox import Inbox
from harness.transport.session import open_session

EVENT_GAP_NS = 100_000_000  # at most one throttled event of a kind per 0.1 s
RECORDS_PER_BATCH = 128  # records in batches (lockstep): a batch goes out at this many records...
RECORDS_MAX_AGE_S = 0.1  # ...or when its oldest record waited this long on the wall clock


def commands_in_batches_argument(p: argparse.ArgumentParser) -> None:
    """``--commands-in-batches``, which the runner gives the plant and the controller it starts itself."""
    p.add_argument("--commands-in-batches", action="store_true",
                   help="lockstep on the sim plant, with the controller the runner started: the recorder does not "
                        "hear commands live; the controller sends their records in its batches, the plant the "
                        "records of commands it refuses as not authentic (docs/wire.md, \"Records in batches\")")


def parse_node_command(prog: str, description: str, argv: list[str] | None = None,
                       extra: Callable[[argparse.ArgumentParser], None] | None = None, *,
                       robots: RobotOf | None = None, resolve_controller: bool = True):
    """A node's command line, its run key (``args.run_key``) and its scenario; bad input ends the process
    with code 2 and the message.

    ``robots`` and ``resolve_controller`` as in harness.contract.scenario: a plant passes False, since it
    never builds the controller (and must not import controller code to validate its options)."""
    p = argparse.ArgumentParser(prog=prog, description=description)
    add_node_arguments(p)
    if extra is not None:
        extra(p)
    args = p.parse_args(argv)
    die_with_parent()
    try:
        if args.key_fd is None and args.key_file is None:
            raise ConfigError(f"{prog}: no run key (--key-fd or --key-file): a run's processes accept only each "
                              "other's messages, and hil run hands them the key")
        args.run_key = auth.read_key_fd(args.key_fd) if args.key_fd is not None else auth.read_key_file(args.key_file)
        return args, load_scenario(args.scenario, robots=robots, resolve_controller=resolve_controller)
    except HilError as exc:
        print(exc, file=sys.stderr)
        raise SystemExit(exit_status(exc)) from None


def add_node_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, type=Path, help="scenario YAML file")
    p.add_argument("--reference", type=Path, help="precomputed reference (.npz) written by the runner")
    p.add_argument("--ns", default=wire.DEFAULT_NAMESPACE, help="key-expression namespace of the run")
    p.add_argument("--port", type=int, help="the runner's loopback port (peer mode)")
    p.add_argument("--listen-port", type=int, help="also listen here, for the run's other processes to dial")
    p.add_argument("--connect-port", type=int, action="append", default=[], help="also dial this loopback port")
    p.add_argument("--zenoh-config", help="zenoh configuration file (default: $HIL_ZENOH_CONFIG, else loopback peer)")
    p.add_argument("--start-timeout", type=float, default=30.0, help="seconds to wait for the runner's start")
    keys = p.add_mutually_exclusive_group()
    keys.add_argument("--key-fd", type=int, help="read the run key from this inherited file descriptor (hil run)")
    keys.add_argument("--key-file", type=Path, help="read the run key from this file (mode 0600)")


def verify_sample(key: bytes | None, sample: zenoh.Sample, payload: bytes | None = None) -> tuple[int, bytes] | None:
    """(sequence number, payload) of a sample that carries ``key``'s MAC (any readable one when ``key`` is None),
    else None. The payload is copied out of Zenoh once (or handed in), for both the MAC and the decoder."""
    att = sample.attachment.to_bytes() if sample.attachment is not None else None
    if key is not None and not auth.plausible(att):  # a stranger's: its payload is not even copied out
        return None
    payload = sample.payload.to_bytes() if payload is None else payload
    seq = wire.seq_from_attachment(att) if key is None else auth.verify(key, str(sample.key_expr), payload, att)
    return None if seq is None else (seq, payload)


def die_with_parent() -> None:
    """Ask the kernel for a SIGTERM when the process that started this one dies (Linux), so even a runner
    killed with SIGKILL on a machine where Zenoh's liveliness cannot tell takes its processes with it; the
    SIGTERM stops the node in order (``Node``). Elsewhere this does nothing: liveliness still does the job."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:  # the parent died before the request was made
        os.kill(os.getpid(), signal.SIGTERM)


PR_SET_PDEATHSIG = 1


class _Packed:
    """A payload already encoded (a batch of records) where ``publish`` expects a message."""

    def __init__(self, data: bytes) -> None:
        self.data = data

    def encode(self) -> bytes:
        return self.data


class Node:
    """One process's presence on the wire.

    With a run key (harness.contract.auth) every message it puts is signed, and ``authentic`` tells a
    received sample from a forged or replayed one; statuses that do not verify are ignored, so nobody
    but the runner starts or stops this process. While the runner's liveliness token is seen, its
    disappearance (the runner died, even by SIGKILL) stops the node as a runner's stop would.
    """

    def __init__(self, name: str, ns: str, port: int | None, zenoh_config: str | None = None,
                 listen_port: int | None = None, connect_ports: tuple[int, ...] = (), key: bytes | None = None) -> None:
        self.name = name
        self.ns = ns
        self.key = key
        self._last_event: dict[str, int] = {}  # kind -> stamp of the last throttled event
        self.stop_reason = ""
        self.session = open_session(port, listen_port=listen_port, connect_ports=tuple(connect_ports),
                                    config_file=zenoh_config)
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._keys: dict[str, str] = {}  # channel -> its full key, which every signature covers
        self._subs: list[zenoh.Subscriber] = []  # kept alive for the session's life
        self._inboxes: list[Inbox] = []  # their watchers end before the session does
        self._seq: dict[str, int] = {}
        self._lock = threading.Lock()
        # records in batches (``record_in_batches``): the channels the recorder hears live, the batch, its age
        self._heard_live: frozenset[str] | None = None
        self._records: list[tuple[str, bytes, bytes]] = []
        self._records_since = 0.0
        self.started = threading.Event()
        self.stopped = threading.Event()  # runner said stop, or the plant finished/aborted
        self.peer_states: dict[str, str] = {}
        # the plant's report of each command it put in force (verified), for whoever measures the loop's latency
        self.on_applied: Callable[[wire.Status], None] | None = None
        self._status_sub = self.session.declare_subscriber(wire.key(ns, wire.STATUS), self._on_status)
        if threading.current_thread() is threading.main_thread():
            # the handler only writes a byte; a thread of ours reads it and sets the stop (see _on_sigterm)
            self._signal_r, self._signal_w = os.pipe()
            os.set_blocking(self._signal_w, False)
            threading.Thread(target=self._stop_on_signal, name="sigterm", daemon=True).start()
            signal.signal(signal.SIGTERM, self._on_sigterm)  # the parent died, or someone asks: stop in order
        self._runner_alive = False
        self._live_sub = self.session.liveliness().declare_subscriber(
            wire.liveliness_key(ns, vocab.RUNNER), self._on_runner_liveliness, history=True)

    def publisher(self, channel: str) -> zenoh.Publisher:
        pub = self._pubs.get(channel)
        if pub is None:
            self._keys[channel] = wire.key(self.ns, channel)
            pub = self.session.declare_publisher(
                self._keys[channel],
                congestion_control=zenoh.CongestionControl.BLOCK,
                express=True,  # no batching: one sample, one write; latency matters more than throughput here
            )
            self._pubs[channel] = pub
            self._seq[channel] = 0
        return pub

    def record_in_batches(self, heard_live: tuple[str, ...] = wire.LOCKSTEP_HEARD_LIVE) -> None:
        """From now on the recorder hears only ``heard_live`` channels live: a message on any other channel is
        still put live for its peers, and its record also joins a batch (``wire.RECORDS``) that goes out every
        RECORDS_PER_BATCH records, after RECORDS_MAX_AGE_S, before any status but ``running``, and at close.
        The batch is signed once; its records carry their sequence numbers, not MACs of their own."""
        self._heard_live = frozenset(heard_live)
        self._records_since = time.monotonic()

    def publish(self, channel: str, msg: wire.Message, seq: int | None = None, record_only: bool = False) -> int:
        """Encode and put ``msg`` on ``channel``; returns its sequence number.

        ``seq`` forces the number, so that a state the plant drops on purpose
        still uses one up and shows in the log as a gap. ``record_only``: nobody but the recorder needs it
        live, so with records in batches it goes only into the batch (without batches it is put as usual).
        """
        pub = self.publisher(channel)
        with self._lock:
            if seq is None:
                seq = self._seq[channel]
            self._seq[channel] = seq + 1
        payload = msg.encode()
        heard_live = self._heard_live
        if heard_live is None or not record_only:
            pub.put(payload, attachment=auth.signed_attachment(self.key, self._keys[channel], seq, payload)
                    if self.key is not None else wire.seq_attachment(seq))
        if heard_live is not None and channel != wire.RECORDS and (record_only or channel not in heard_live):
            # the batch's MAC covers its records: each carries its sequence number only
            self._batch(channel, payload, wire.seq_attachment(seq))
        return seq

    def keep_refused(self, channel: str) -> None:
        """With records in batches: a sample refused as not authentic, which the recorder did not hear, joins the
        batch as an empty record (no payload, no attachment), which the recorder counts as unauthenticated
        (``samples_unauthenticated``) like one it heard. Nothing of what a stranger sent is kept or sized, so no
        size of it can fail a batch. Without batches: nothing, the recorder heard it itself."""
        if self._heard_live is not None:
            self._batch(channel, b"", b"")

    def _batch(self, channel: str, payload: bytes, att: bytes) -> None:
        with self._lock:
            self._records.append((channel, payload, att))
            full = (len(self._records) >= RECORDS_PER_BATCH
                    or time.monotonic() - self._records_since >= RECORDS_MAX_AGE_S)
        if full:
            self.flush_records()

    def flush_records(self) -> None:
        """Put the batch of records now (nothing when it is empty)."""
        with self._lock:
            records, self._records = self._records, []
            self._records_since = time.monotonic()
        if records:
            self.publish(wire.RECORDS, _Packed(wire.pack_records(records)))

    def verified(self, sample: zenoh.Sample, payload: bytes | None = None) -> tuple[int, bytes] | None:
        """``verify_sample`` with this node's key."""
        return verify_sample(self.key, sample, payload)

    def status(self, state: str, stamp_ns: int | None = None, detail: str = "", record_only: bool = False,
               **applied) -> None:
        stamp = time.time_ns() if stamp_ns is None else stamp_ns
        if state != vocab.RUNNING:
            self.flush_records()  # every record of the run reaches the recorder before the run's end does
        self.publish(wire.STATUS, wire.Status(stamp, self.name, state, detail=detail, **applied),
                     record_only=record_only)

    def event(self, kind: str, stamp_ns: int, severity: str = "info", detail: str = "", throttle: bool = False) -> bool:
        """Put an event; ``throttle``: at most one of this kind every EVENT_GAP_NS (a flood must not flood the log).
        True when it was put."""
        if throttle:
            if stamp_ns - self._last_event.get(kind, -(10**18)) < EVENT_GAP_NS:
                return False
            self._last_event[kind] = stamp_ns
        self.publish(wire.EVENT, wire.Event(stamp_ns, self.name, kind, severity, detail))
        return True

    def subscribe(self, channel: str, callback: Callable[[zenoh.Sample], None] | None = None):
        """Subscribe to a channel; without a callback, samples go to a queue that is returned."""
        if callback is None:
            q: queue.SimpleQueue = queue.SimpleQueue()
            self._subs.append(self.session.declare_subscriber(wire.key(self.ns, channel), q.put))
            return q
        sub = self.session.declare_subscriber(wire.key(self.ns, channel), callback)
        self._subs.append(sub)
        return sub

    def inbox(self, channel: str) -> Inbox:
        """A channel's samples, received on the thread that waits for them (harness.transport.inbox); it ends its
        waits once this node is stopped, and is closed with the node."""
        inbox = Inbox(self.session, wire.key(self.ns, channel), self.stopped)
        self._inboxes.append(inbox)
        return inbox

    def _on_sigterm(self, signum, _frame) -> None:
        # runs in the main thread between two of its bytecodes, perhaps while that thread holds the stop
        # event's lock (a second SIGTERM during the first one's Event.set did, and the node hung for good):
        # so no lock here, only a write that another thread acts on
        try:
            os.write(self._signal_w, b"T")
        except (OSError, TypeError):  # full of earlier SIGTERMs (one is enough), or the node is closed
            pass

    def _stop_on_signal(self) -> None:
        try:
            got = os.read(self._signal_r, 1)  # b"" once close() closed the other end
        except OSError:
            return
        finally:
            os.close(self._signal_r)
        if not got:
            return
        self.stop_reason = self.stop_reason or "SIGTERM (the runner died, or the process was asked to stop)"
        self.stopped.set()

    def _on_runner_liveliness(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self._runner_alive = True
        elif self._runner_alive:
            self.stop_reason = self.stop_reason or "the runner is gone (its liveliness token vanished)"
            self.stopped.set()

    def _on_status(self, sample: zenoh.Sample) -> None:
        att = sample.attachment
        if self.key is not None and not auth.plausible(att.to_bytes() if att is not None else None):
            return  # a stranger's: not even its payload is read
        payload = sample.payload.to_bytes()
        try:
            st = wire.Status.decode(payload)
        except wire.WireError:
            return
        if st.node == self.name:  # our own (or a forgery of one): nothing to act on, no MAC to spend
            return
        if self.verified(sample, payload) is None:
            return
        if st.node == vocab.PLANT and st.state == vocab.RUNNING and self.on_applied is not None:
            self.on_applied(st)
        if st.state in (vocab.READY, vocab.FINISHED, vocab.ABORTED, vocab.STOP, vocab.START):
            self.peer_states[st.node] = st.state
        if st.node == vocab.RUNNER and st.state == vocab.START:
            version, _ = wire.parse_handshake(st.detail)
            if version != wire.WIRE_VERSION:
                self.stop_reason = (f"the runner speaks wire version {version}, this {self.name} speaks "
                                    f"{wire.WIRE_VERSION} (docs/wire.md): not starting")
                self.stopped.set()
                return
            self.started.set()
        if (st.node == vocab.RUNNER and st.state == vocab.STOP) or st.state in vocab.ENDED:
            self.stop_reason = self.stop_reason or f"{st.node} said {st.state}"
            self.stopped.set()

    def announce_and_wait(self, timeout_s: float) -> bool:
        """Say ready, naming the peers heard so far, until the runner says start.

        A peer's ready heard here proves its link to us carries its subscriptions
        (they were declared before it spoke), so our messages to it will not be
        lost; the runner starts the run only when every process has heard every
        other one.
        """
        # everything built so far (modules, models, the plan) lives for the whole run: out of the collector's
        # sight, a full collection during the run scans only what the run allocates (13-17 ms of pause per
        # full collection of a process with MuJoCo, pinocchio and PIQP loaded, more than a control period)
        gc.freeze()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            heard = [n for n in self.peer_states if n != vocab.RUNNER]
            self.status(vocab.READY, detail=wire.handshake_detail(heard))
            if self.started.wait(0.05):
                return True
            if self.stopped.is_set():
                return False
        return False

    def close(self) -> None:
        for inbox in self._inboxes:
            inbox.close()
        try:
            self.flush_records()
        except Exception:  # a session already gone takes the batch with it; closing must still finish
            pass
        w = getattr(self, "_signal_w", None)
        if w is not None:  # the signal thread ends (its read sees the end of the pipe)
            self._signal_w = None
            os.close(w)
        try:
            self.session.close()
        except Exception:  # closing twice or after the peer vanished is not our problem
            pass
