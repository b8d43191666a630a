"""What a run said, without when it was heard: per-channel digests two lockstep runs of one seed share.

The seal's digests (harness.log.seal) cover each message's log time, the wall clock at which the recorder
heard it, so no two runs have the same seal. ``content_digests`` hashes, per wire channel of the run's
namespace, every message's (sequence, data) in sequence order: in lockstep the plant's clock is its physics
time and every random draw comes from the scenario's seed, so two runs of one seed must give the same digest
on every channel. The status channel is left out: its handshake and the runner's start and stop carry wall
times and count the ready messages each process sent while waiting for its peers.
"""

from __future__ import annotations

import hashlib
import struct
from pathlib import Path

from mcap.reader import SeekingReader

from harness.contract import wire
from harness.contract.errors import LogError
from harness.log.reader import check_complete, namespace_of, summary_channels

LEFT_OUT = frozenset({wire.STATUS})  # channels whose content carries the wall clock
_SEQ = struct.Struct("<QI")


def content_digests(path: str | Path) -> dict[str, str]:
    """Channel suffix -> SHA-256 over its messages' (sequence, length, data), sorted by sequence (the order
    messages are heard in varies from run to run; their sequence numbers do not). LogError for a log that is
    missing, truncated or unreadable."""
    path = Path(path)
    check_complete(path)
    rows: dict[str, list[tuple[int, bytes]]] = {}
    try:
        with open(path, "rb") as f:
            reader = SeekingReader(f, validate_crcs=True)
            infos = summary_channels(reader, path, "MCAP file without a summary section")
            ns = namespace_of(path, infos, None)
            wanted = {c.id: c.channel for c in infos if c.namespace == ns and c.channel not in LEFT_OUT}
            for _schema, channel, m in reader.iter_messages(log_time_order=False):
                suffix = wanted.get(channel.id)
                if suffix is not None:
                    rows.setdefault(suffix, []).append((m.sequence, bytes(m.data)))
    except LogError:
        raise
    except Exception as exc:  # mcap raises several types
        raise LogError(f"{path}: unreadable MCAP ({type(exc).__name__}: {exc})") from exc
    out = {}
    for suffix, msgs in sorted(rows.items()):
        h = hashlib.sha256()
        for seq, data in sorted(msgs):
            h.update(_SEQ.pack(seq, len(data)))
            h.update(data)
        out[suffix] = h.hexdigest()
    return out
