"""Processes for the recorder tests: a wire publisher and a recorder, each run as a real OS process.

    python tests/_recorder_helpers.py publish --port P --ns NS --steps N [--rate HZ] [--duration S] [--sent FILE]
    python tests/_recorder_helpers.py record --port P --ns NS --out FILE

The test process imports ``messages_for_step`` to know, byte for byte, what was sent.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from harness.contract import vocabulary as vocab  # noqa: E402
from harness.contract import wire  # noqa: E402
from harness.transport.session import open_session  # noqa: E402

NQ = 3
NAMES = ("j1", "j2", "j3")
PERIOD_NS = 10_000_000
UNKNOWN = "bogus"  # a key under NS that is not a wire channel


def messages_for_step(k: int) -> list[tuple[str, int, bytes]]:
    """(channel, seq, payload) published at step k; deterministic, so the test can rebuild them."""
    rng = np.random.default_rng(k)
    t = 1_000_000_000 + k * PERIOD_NS  # a run clock that does not start at 0, to see stamps survive
    q = rng.normal(size=NQ)
    out = [
        (wire.STATE, k, wire.JointState(t, NAMES, q, rng.normal(size=NQ), rng.normal(size=NQ)).encode()),
        (wire.COMMAND, k, wire.TorqueCommand(t + 1000, k, rng.normal(size=NQ)).encode()),
        (wire.REFERENCE, k, wire.Reference(t + 1000, k, q, np.zeros(NQ), np.zeros(NQ), rng.normal(size=3)).encode()),
    ]
    if k % 10 == 0:
        out.append((wire.EVENT, k // 10, wire.Event(t, "plant", "tick", "info", f"step {k}").encode()))
        out.append((wire.STATUS, k // 10, wire.Status(t + 2000, "plant", vocab.RUNNING, k // 10, k, t + 2000).encode()))
    if k % 50 == 0:
        out.append((UNKNOWN, k // 50, b"not a wire message"))
    return out


def _publish(args: argparse.Namespace) -> int:
    session = open_session(args.port)
    pubs = {}
    for ch in (*wire.CHANNELS, UNKNOWN):
        pubs[ch] = session.declare_publisher(f"{args.ns}/{ch}", congestion_control=zenoh.CongestionControl.BLOCK)
    # Publish only once the recorder's subscription has reached us, or the first samples go nowhere.
    deadline = time.monotonic() + 15
    while not all(p.matching_status for p in pubs.values()):
        if time.monotonic() > deadline:
            print("publisher: no subscriber matched within 15 s", file=sys.stderr)
            return 3
        time.sleep(0.01)
    sent = []
    t_start = time.monotonic()
    k = 0
    while (args.duration is None and k < args.steps) or (args.duration is not None and time.monotonic() - t_start < args.duration):
        for ch, seq, payload in messages_for_step(k):
            pubs[ch].put(payload, attachment=wire.seq_attachment(seq))
            sent.append((ch, seq, time.time_ns()))
        k += 1
        if args.rate:
            time.sleep(max(0.0, t_start + k / args.rate - time.monotonic()))
    if args.sent:
        Path(args.sent).write_text(json.dumps(sent))
    time.sleep(0.2)  # let the last samples leave before the session closes
    session.close()
    return 0


def _record(args: argparse.Namespace) -> int:
    from harness.log.recorder import Recorder

    session = open_session(args.port, hub=True)
    rec = Recorder(args.out, session, args.ns, metadata={"run": {"scenario": "killed"}},
                   attachments=[("note.txt", b"recorded by a process that will be killed", "text/plain")])
    rec.start()
    print("ready", flush=True)
    while True:  # until SIGKILL
        time.sleep(1)


def main() -> int:
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("publish")
    a.add_argument("--port", type=int, required=True)
    a.add_argument("--ns", required=True)
    a.add_argument("--steps", type=int, default=100)
    a.add_argument("--rate", type=float, default=0.0)
    a.add_argument("--duration", type=float)
    a.add_argument("--sent")
    b = sub.add_parser("record")
    b.add_argument("--port", type=int, required=True)
    b.add_argument("--ns", required=True)
    b.add_argument("--out", required=True)
    args = p.parse_args()
    return _publish(args) if args.cmd == "publish" else _record(args)


if __name__ == "__main__":
    sys.exit(main())
