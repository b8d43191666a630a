"""A controller written from docs/wire.md alone: eclipse-zenoh, rosbags for CDR, numpy, the standard library.
It imports nothing from the harness.

    python examples/foreign_controller/pd_controller.py RUN_FOLDER/connect.json [--kp 60 --kd 3]

It joins a run whose scenario says ``controller: {kind: external}``: dials the endpoints in connect.json,
reads the run key and the joint reference, says ready (naming the plant once heard) until the runner's
start, then answers every state with a command (joint PD on the reference: tau = kp e + kd e_dot, no
model) and the reference it used, each signed with the run key, and exits on the runner's stop.
"""

from __future__ import annotations

import argparse
import hashlib
import hmac
import json
import struct
import sys
import threading
import time

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

# the definitions of docs/wire.md, "Message definitions" (only what this controller reads or writes)
HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
DEFS = {
    "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/msg/Header": HEADER,
    "geometry_msgs/msg/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "sensor_msgs/msg/JointState": "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
                                  "float64[] effort\n",
    "hil_msgs/msg/TorqueCommand": "std_msgs/Header header\nuint32 state_seq\nfloat64[] effort\n",
    "hil_msgs/msg/Reference": "std_msgs/Header header\nuint32 state_seq\nfloat64[] position\nfloat64[] velocity\n"
                              "float64[] acceleration\ngeometry_msgs/Point ee_position\n",
    "hil_msgs/msg/Status": "std_msgs/Header header\nstring node\nstring state\nuint32 applied_command_seq\n"
                           "uint32 applied_state_seq\nint64 applied_at_ns\nstring detail\n",
}
WIRE_VERSION = "1"
NODE = "controller"

TS = get_typestore(Stores.EMPTY)
TS.register({k: v for name, text in DEFS.items() for k, v in get_types_from_msg(text, name).items()})
T = TS.types


class Wire:
    """Signed puts and verified samples (docs/wire.md, "The attachment")."""

    def __init__(self, session: zenoh.Session, ns: str, key: bytes) -> None:
        self.s, self.ns, self.key = session, ns, key
        self.pubs: dict[str, zenoh.Publisher] = {}
        self.seq: dict[str, int] = {}

    def _mac(self, key_expr: str, seq: int, payload: bytes) -> bytes:
        h = hmac.new(self.key, key_expr.encode(), hashlib.sha256)
        h.update(struct.pack("<Q", seq))
        h.update(payload)
        return h.digest()[:16]

    def put(self, channel: str, typename: str, msg) -> None:
        key_expr = f"{self.ns}/{channel}"
        pub = self.pubs.get(channel) or self.pubs.setdefault(channel, self.s.declare_publisher(key_expr))
        payload = bytes(TS.serialize_cdr(msg, typename))
        seq = self.seq.get(channel, 0)
        self.seq[channel] = seq + 1
        pub.put(payload, attachment=struct.pack("<Q", seq) + self._mac(key_expr, seq, payload))

    def verified(self, sample: zenoh.Sample) -> tuple[int, bytes] | None:
        att = sample.attachment.to_bytes() if sample.attachment is not None else b""
        payload = sample.payload.to_bytes()
        if len(att) != 24:
            return None
        seq = struct.unpack_from("<Q", att)[0]
        if not hmac.compare_digest(att[8:], self._mac(str(sample.key_expr), seq, payload)):
            return None
        return seq, payload


def header(stamp_ns: int):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
                                    frame_id="")


def status(state: str, detail: str = ""):
    return T["hil_msgs/msg/Status"](header=header(time.time_ns()), node=NODE, state=state, applied_command_seq=0,
                                    applied_state_seq=0, applied_at_ns=0, detail=detail)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("connect", help="the run's connect.json")
    ap.add_argument("--kp", type=float, default=60.0)
    ap.add_argument("--kd", type=float, default=3.0)
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for the runner's start")
    a = ap.parse_args(argv)
    doc = json.load(open(a.connect))
    if doc["wire_version"] != WIRE_VERSION:
        print(f"this controller speaks wire version {WIRE_VERSION}, the run {doc['wire_version']}", file=sys.stderr)
        return 2
    key = open(doc["key_file"], "rb").read()
    ref = np.load(doc["reference"])
    q_ref, dq_ref, ddq_ref, ee_ref = ref["q"], ref["dq"], ref["ddq"], ref["ee"]
    lockstep = doc["clock"] == "lockstep"
    conf = zenoh.Config.from_json5(json.dumps({"mode": "peer", "connect": {"endpoints": doc["connect"]},
                                               "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}))
    session = zenoh.open(conf)
    w = Wire(session, doc["namespace"], key)
    ns = doc["namespace"]
    heard: set[str] = set()
    started, stopped = threading.Event(), threading.Event()
    answering = threading.Lock()

    def on_status(sample: zenoh.Sample) -> None:
        v = w.verified(sample)
        if v is None:
            return
        st = TS.deserialize_cdr(v[1], "hil_msgs/msg/Status")
        if st.node == NODE:
            return
        if st.state == "ready":
            heard.add(st.node)
        if st.node == "runner" and st.state == "start":
            started.set()
        if (st.node == "runner" and st.state == "stop") or st.state in ("finished", "aborted"):
            stopped.set()

    def on_state(sample: zenoh.Sample) -> None:
        v = w.verified(sample)
        if v is None:
            return
        seq, payload = v
        st = TS.deserialize_cdr(payload, "sensor_msgs/msg/JointState")
        k = min(seq, len(q_ref) - 1)
        q, dq = np.asarray(st.position), np.asarray(st.velocity)
        tau = a.kp * (q_ref[k] - q) + a.kd * (dq_ref[k] - dq)
        stamp = st.header.stamp.sec * 10**9 + st.header.stamp.nanosec
        out = stamp if lockstep else time.time_ns()
        with answering:
            w.put("command", "hil_msgs/msg/TorqueCommand",
                  T["hil_msgs/msg/TorqueCommand"](header=header(out), state_seq=seq % 2**32, effort=tau))
            x, y, z = ee_ref[k]
            w.put("reference", "hil_msgs/msg/Reference", T["hil_msgs/msg/Reference"](
                header=header(stamp), state_seq=seq % 2**32, position=q_ref[k], velocity=dq_ref[k],
                acceleration=ddq_ref[k], ee_position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=float(z))))

    subs = [session.declare_subscriber(f"{ns}/status", on_status), session.declare_subscriber(f"{ns}/state", on_state)]
    try:
        deadline = time.monotonic() + a.timeout
        while not started.is_set():
            if time.monotonic() > deadline or stopped.is_set():
                print("no start from the runner", file=sys.stderr)
                return 2
            w.put("status", "hil_msgs/msg/Status", status("ready", json.dumps(
                {"wire": WIRE_VERSION, "heard": sorted(heard - {"runner"})})))
            started.wait(0.05)
        stopped.wait()
        return 0
    finally:
        with answering:
            for s in subs:
                s.undeclare()
            session.close()


if __name__ == "__main__":
    sys.exit(main())
