"""The plant's side of the wire, shared by plant_sim and fr3_bridge: which commands count, what they add up
to, and how the plant says what took effect and how the run ended.

A command sample is usable when it is authentic (signed with the run key: harness.contract.auth),
decodes, answers a state this plant sent recently (one of the last ``STATE_WINDOW``), and has one finite
value per joint (``command_problem``). A forged one is counted in ``commands_unauthenticated``, any other
refusal in ``commands_rejected``; each is reported as an event (``command_unauthenticated``,
``command_rejected``; throttled by the node, so a flood cannot flood the log).
Usable commands take effect in the order of the states they answer: one answering an older state than
the command in force was overtaken and is dropped (``apply`` returns False), and so is a second copy of
the command in force (a duplicate on the link takes effect once). Since only states the plant
sent count, no sequence number a sender picks can lock out the real controller. Each newly applied command is reported
as ``Status(running, applied_command_seq, applied_state_seq, applied_at_ns)``, which is what the
log's latency and drop metrics are computed from; the final ``Status(finished|aborted)`` carries the
counters as a ``FinalStatus``. When a command arrives and when it is applied is the plant's business
(plant_sim adds injected latency; the bridge applies the newest at its next 1 kHz cycle).
"""

from __future__ import annotations

import collections
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from harness.contract import vocabulary as vocab
from harness.contract import wire
from harness.contract.vocabulary import FinalStatus
from harness.transport.node import Node

STATE_WINDOW = 64  # a command may answer one of the last this many states sent (0.64 s at 100 Hz)
_U32 = 1 << 32


@dataclass
class Command:
    seq: int
    state_seq: int
    effort: np.ndarray  # full joint torque, gravity included, Nm


@dataclass
class Opened:
    """A command sample verified and decoded, before the plant judges it: ``open`` makes it on any thread
    (the bridge: Zenoh's), so the HMAC and the decoding stay out of a 1 kHz loop."""

    key_expr: str
    attachment_bytes: int
    seq: int | None = None  # None: not authentic
    cmd: wire.TorqueCommand | None = None
    error: str = ""  # authentic but undecodable
    problem: str | None = None  # decoded, but not one finite value per joint (command_problem)
    keep: bool = False  # not authentic, and the recorder did not hear it: counted from this node's batch


def _now(fn: Callable[..., None], *args) -> None:
    fn(*args)


def command_problem(effort: np.ndarray, nq: int) -> str | None:
    """Why a commanded torque vector is unusable, or None when it is usable."""
    if effort.shape != (nq,):
        return f"{effort.shape[0] if effort.ndim == 1 else effort.shape} values, robot has {nq} joints"
    if not np.isfinite(effort).all():
        return f"non-finite values at joints {np.flatnonzero(~np.isfinite(effort)).tolist()}"
    return None


class PlantEndpoint:
    def __init__(self, node: Node, nq: int, *, echo: bool = False,
                 defer: Callable[..., None] | None = None, applied_live: bool = True,
                 keep_refused: bool = False) -> None:
        """``echo``: print each event to stderr as well (the bridge, whose log a person reads on a real arm).
        ``defer(fn, *args)`` runs each put (events, applied statuses); by default at once, on the caller's
        thread. The bridge hands them to its publisher thread: its 1 kHz loop never waits on Zenoh.
        ``applied_live`` False: the applied statuses are for the log only (``Node.publish``'s record_only), as
        when no controller could learn a latency from them (lockstep with none injected: always 0).
        ``keep_refused``: the recorder does not hear commands live (lockstep, the controller the runner started
        sends its own in its batches), so a command that is not authentic goes to it in this node's batches as
        an empty record (``Node.keep_refused``), counted there as if heard (``samples_unauthenticated``)."""
        self.node = node
        self.applied_live = applied_live
        self.keep_refused = keep_refused
        self._defer = defer if defer is not None else _now
        self.nq = nq
        self.echo = echo
        self.counters = FinalStatus()
        # commands that came too late to take effect (a newer one, or the same one, was in force): with the
        # link reordering or duplicating, the proof that none rolled the arm back; both plants count them
        self.counters.extra["commands_stale"] = 0
        self.applied = (-1, -1)  # (state seq, command seq) of the command in force
        self._recent = collections.deque(maxlen=STATE_WINDOW)  # state seqs sent, newest last
        self._recent_set: set[int] = set()

    def sent_state(self, seq: int) -> None:
        """Record that state ``seq`` went out: commands may answer it from now on."""
        if len(self._recent) == self._recent.maxlen:
            self._recent_set.discard(self._recent[0])
        self._recent.append(seq)
        self._recent_set.add(seq)

    def event(self, kind: str, severity: str, detail: str, now_ns: int | None = None, throttle: bool = False) -> None:
        now_ns = time.time_ns() if now_ns is None else now_ns
        self._defer(self._put_event, kind, severity, detail, now_ns, throttle)

    def _put_event(self, kind: str, severity: str, detail: str, now_ns: int, throttle: bool) -> None:
        if self.node.event(kind, now_ns, severity, detail, throttle) and self.echo:
            print(f"{self.node.name}: {severity} {kind}: {detail}", file=sys.stderr, flush=True)

    def open(self, sample) -> Opened:
        """Verify and decode a command sample; touches no counter, so any thread may call it."""
        att = sample.attachment.to_bytes() if sample.attachment is not None else b""
        opened = Opened(str(sample.key_expr), len(att))
        got = self.node.verified(sample)
        if got is not None:
            opened.seq, payload = got
            try:
                opened.cmd = wire.TorqueCommand.decode(payload)
                opened.problem = command_problem(opened.cmd.effort, self.nq)
            except wire.WireError as exc:
                opened.error = str(exc)
        elif self.keep_refused:
            opened.keep = True
        return opened

    def receive(self, sample, now_ns: int) -> tuple[Command | None, int | None]:
        """(the command, if usable; the state it answers, if that much decoded and the sample is authentic)."""
        return self.judge(self.open(sample), now_ns)

    def judge(self, opened: Opened, now_ns: int) -> tuple[Command | None, int | None]:
        """``receive`` for a sample already opened."""
        if opened.seq is None:
            self.counters.commands_unauthenticated += 1
            if opened.keep:  # for the recorder, which does not hear commands live (keep_refused): a count only
                self._defer(self.node.keep_refused, wire.COMMAND)
            self.event(vocab.COMMAND_UNAUTHENTICATED, vocab.ERROR,
                       f"refused a command on {opened.key_expr} that does not carry this run's MAC "
                       f"({opened.attachment_bytes}-byte attachment): not from the run's controller", now_ns, throttle=True)
            return None, None
        seq, cmd = opened.seq, opened.cmd
        if cmd is None:
            self._reject(f"undecodable: {opened.error}", now_ns)
            return None, None
        if seq >= _U32:
            why = f"sequence number {seq} does not fit the status record's uint32"
        elif cmd.state_seq not in self._recent_set:
            why = f"answers state {cmd.state_seq}, not one of the last {STATE_WINDOW} states sent"
        else:
            why = opened.problem
        if why is not None:
            self._reject(f"state_seq {cmd.state_seq}: {why}", now_ns)
            return None, cmd.state_seq
        return Command(seq, cmd.state_seq, cmd.effort), cmd.state_seq

    def _reject(self, why: str, now_ns: int) -> None:
        self.counters.commands_rejected += 1
        self.event(vocab.COMMAND_REJECTED, vocab.WARN, why, now_ns, throttle=True)

    def apply(self, cmd: Command, now_ns: int) -> bool:
        """Put ``cmd`` in force unless one answering a newer state, or ``cmd`` itself, already is; report it. True
        when it took effect."""
        if (cmd.state_seq, cmd.seq) <= self.applied:
            self.counters.extra["commands_stale"] += 1
            return False  # arrived late, overtaken by a newer command already in force, or a duplicate
        self.applied = (cmd.state_seq, cmd.seq)
        self.counters.commands_applied += 1
        self._defer(self._put_applied, cmd.seq, cmd.state_seq, now_ns)
        return True

    def _put_applied(self, seq: int, state_seq: int, now_ns: int) -> None:
        self.node.status(vocab.RUNNING, now_ns, record_only=not self.applied_live, applied_command_seq=seq,
                         applied_state_seq=state_seq, applied_at_ns=now_ns)

    def finish(self, outcome: str, stamp_ns: int) -> None:
        """The run's last word: finished or aborted, with the counters."""
        self.node.status(outcome, stamp_ns, detail=self.counters.to_json())
