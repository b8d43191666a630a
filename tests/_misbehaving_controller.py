"""An external controller that gets one thing of the wire wrong, for ``hil conform``'s tests.

    python tests/_misbehaving_controller.py CONNECT_JSON --fault FAULT [--exit N]

It joins like ``examples/foreign_controller/pd_controller.py`` (ready until the runner's start, then a
joint PD command and the reference for each state, exit on the stop) but with the harness's own codecs,
and FAULT changes one thing:

- ``none``: nothing (the control case);
- ``twice``: every state answered by two commands;
- ``wrong_seq``: each command names a state 1000 after the one it answers (one never sent);
- ``nan``: every command's first joint NaN;
- ``silent``: ready, then no command at all;
- ``wrong_key``: everything signed with a key of its own;
- ``wrong_length``: one value more than the robot has joints;
- ``one_wrong_length``: that for state 50 only;
- ``wire_version``: announces wire version 0.

``--exit N``: the exit status after the stop (default 0).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from harness.contract import auth, wire  # noqa: E402
from harness.contract import vocabulary as vocab  # noqa: E402
from harness.transport.session import open_session  # noqa: E402

FAULTS = ("none", "twice", "wrong_seq", "nan", "silent", "wrong_key", "wrong_length", "one_wrong_length",
          "wire_version")
KP, KD = 60.0, 3.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("connect")
    ap.add_argument("--fault", choices=FAULTS, default="none")
    ap.add_argument("--exit", type=int, default=0)
    a = ap.parse_args(argv)
    doc = json.loads(Path(a.connect).read_text())
    key = auth.new_key() if a.fault == "wrong_key" else auth.read_key_file(doc["key_file"])
    ref = np.load(doc["reference"])
    q_ref, dq_ref, ddq_ref, ee_ref = ref["q"], ref["dq"], ref["ddq"], ref["ee"]
    lockstep = doc["clock"] == "lockstep"
    ns = doc["namespace"]
    ports = [int(e.rsplit(":", 1)[1]) for e in doc["connect"]]
    session = open_session(ports[0], connect_ports=tuple(ports[1:]))
    pubs: dict[str, object] = {}
    seqs: dict[str, int] = {}
    lock = threading.Lock()
    started, stopped = threading.Event(), threading.Event()
    heard: set[str] = set()

    def put(channel: str, msg: wire.Message) -> None:
        k = wire.key(ns, channel)
        pub = pubs.get(channel) or pubs.setdefault(channel, session.declare_publisher(k))
        payload = msg.encode()
        seq = seqs.get(channel, 0)
        seqs[channel] = seq + 1
        pub.put(payload, attachment=auth.signed_attachment(key, k, seq, payload))

    def on_status(sample) -> None:
        seq = auth.verify(key, str(sample.key_expr), sample.payload.to_bytes(), _att(sample))
        if seq is None:
            return
        st = wire.Status.decode(sample.payload.to_bytes())
        if st.state == vocab.READY:
            heard.add(st.node)
        if st.node == vocab.RUNNER and st.state == vocab.START:
            started.set()
        if (st.node == vocab.RUNNER and st.state == vocab.STOP) or st.state in vocab.ENDED:
            stopped.set()

    def on_state(sample) -> None:
        payload = sample.payload.to_bytes()
        k = auth.verify(key, str(sample.key_expr), payload, _att(sample))
        if k is None or a.fault == "silent":
            return
        st = wire.JointState.decode(payload)
        i = min(k, len(q_ref) - 1)
        tau = KP * (q_ref[i] - st.position) + KD * (dq_ref[i] - st.velocity)
        if a.fault == "nan":
            tau[0] = np.nan
        if a.fault == "wrong_length" or (a.fault == "one_wrong_length" and k == 50):
            tau = np.append(tau, 0.0)
        answers = k + 1000 if a.fault == "wrong_seq" else k  # a state never sent, however late the answer
        out = st.stamp_ns if lockstep else time.time_ns()
        with lock:
            if stopped.is_set():
                return
            for _ in range(2 if a.fault == "twice" else 1):
                put(wire.COMMAND, wire.TorqueCommand(out, answers % 2**32, tau))
            put(wire.REFERENCE, wire.Reference(st.stamp_ns, answers % 2**32, q_ref[i], dq_ref[i], ddq_ref[i], ee_ref[i]))

    subs = [session.declare_subscriber(wire.key(ns, wire.STATUS), on_status),
            session.declare_subscriber(wire.key(ns, wire.STATE), on_state)]
    version = "0" if a.fault == "wire_version" else wire.WIRE_VERSION
    try:
        deadline = time.monotonic() + 30
        while not started.is_set() and not stopped.is_set() and time.monotonic() < deadline:
            detail = json.dumps({"wire": version, "heard": sorted(heard - {vocab.RUNNER, vocab.CONTROLLER})})
            put(wire.STATUS, wire.Status(time.time_ns(), vocab.CONTROLLER, vocab.READY, detail=detail))
            started.wait(0.05)
        stopped.wait(60)
        return a.exit
    finally:
        with lock:
            stopped.set()
            for s in subs:
                s.undeclare()
        session.close()


def _att(sample) -> bytes | None:
    return sample.attachment.to_bytes() if sample.attachment is not None else None


if __name__ == "__main__":
    sys.exit(main())
