"""The plant's side of the wire, shared by plant_sim and fr3_bridge: which commands count, what they add up
to, and how the plant says what took effect and how the run ended.

A command sample is usable when it decodes, carries a sequence number, has one finite value per joint
(``command_problem``); anything else is counted in ``commands_rejected`` and reported as a
``command_rejected`` event (at most one per kind every ``EVENT_GAP_NS``, so a flood of bad commands
cannot flood the log). Usable commands take effect in sequence order: one older than the command in
force was overtaken and is dropped (``apply`` returns False). Each newly applied command is reported
as ``Status(running, applied_command_seq, applied_state_seq, applied_at_ns)``, which is what the
log's latency and drop metrics are computed from; the final ``Status(finished|aborted)`` carries the
counters as a ``FinalStatus``. When a command arrives and when it is applied is the plant's business
(plant_sim adds injected latency; the bridge applies the newest at its next 1 kHz cycle).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np

from harness.contract import vocabulary as vocab
from harness.contract import wire
from harness.contract.vocabulary import FinalStatus
from harness.transport.node import Node

EVENT_GAP_NS = 100_000_000  # at most one throttled event of a kind per 0.1 s


@dataclass
class Command:
    seq: int
    state_seq: int
    effort: np.ndarray  # full joint torque, gravity included, Nm


def command_problem(effort: np.ndarray, nq: int) -> str | None:
    """Why a commanded torque vector is unusable, or None when it is usable."""
    if effort.shape != (nq,):
        return f"{effort.shape[0] if effort.ndim == 1 else effort.shape} values, robot has {nq} joints"
    if not np.all(np.isfinite(effort)):
        return f"non-finite values at joints {np.flatnonzero(~np.isfinite(effort)).tolist()}"
    return None


class PlantEndpoint:
    def __init__(self, node: Node, nq: int, *, echo: bool = False) -> None:
        """``echo``: print each event to stderr as well (the bridge, whose log a person reads on a real arm)."""
        self.node = node
        self.nq = nq
        self.echo = echo
        self.counters = FinalStatus()
        self.applied_seq = -1  # the command in force
        self._last_event: dict[str, int] = {}

    def event(self, kind: str, severity: str, detail: str, now_ns: int | None = None, throttle: bool = False) -> None:
        now_ns = time.time_ns() if now_ns is None else now_ns
        if throttle and now_ns - self._last_event.get(kind, -(10**18)) < EVENT_GAP_NS:
            return
        self._last_event[kind] = now_ns
        self.node.event(kind, now_ns, severity, detail)
        if self.echo:
            print(f"{self.node.name}: {severity} {kind}: {detail}", file=sys.stderr, flush=True)

    def receive(self, sample, now_ns: int) -> tuple[Command | None, int | None]:
        """(the command, if usable; the state it answers, if that much decoded)."""
        try:
            cmd = wire.TorqueCommand.decode(sample.payload.to_bytes())
        except wire.WireError as exc:
            self._reject(f"undecodable: {exc}", now_ns)
            return None, None
        seq = wire.seq_from_attachment(sample.attachment.to_bytes() if sample.attachment is not None else None)
        why = "no sequence number" if seq is None else command_problem(cmd.effort, self.nq)
        if why is not None:
            self._reject(f"state_seq {cmd.state_seq}: {why}", now_ns)
            return None, cmd.state_seq
        return Command(seq, cmd.state_seq, cmd.effort), cmd.state_seq

    def _reject(self, why: str, now_ns: int) -> None:
        self.counters.commands_rejected += 1
        self.event(vocab.COMMAND_REJECTED, vocab.WARN, why, now_ns, throttle=True)

    def apply(self, cmd: Command, now_ns: int) -> bool:
        """Put ``cmd`` in force unless a newer one already is; report it. True when it took effect."""
        if cmd.seq < self.applied_seq:
            return False  # arrived late, overtaken by a newer command already in force
        self.applied_seq = cmd.seq
        self.counters.commands_applied += 1
        self.node.status(vocab.RUNNING, now_ns, applied_command_seq=cmd.seq, applied_state_seq=cmd.state_seq,
                         applied_at_ns=now_ns)
        return True

    def finish(self, outcome: str, stamp_ns: int) -> None:
        """The run's last word: finished or aborted, with the counters."""
        self.node.status(outcome, stamp_ns, detail=self.counters.to_json())
