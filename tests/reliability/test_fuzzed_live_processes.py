"""A live plant and controller fed garbage that carries the run's own MAC (the worst case: a buggy insider
rather than a stranger): mutated and random commands and states, wrong lengths, NaN, stale or future
states, oversized sequence numbers. Neither process may crash, the real loop keeps running to the end,
and every refusal is counted."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import numpy as np
import yaml

from conftest import ROOT
from harness.contract import auth, wire
from harness.contract import vocabulary as vocab
from harness.run.runner import Watch
from harness.transport.session import free_port, open_session

CT = ROOT / "scenarios" / "computed_torque.yaml"


def _garbage(rng: np.random.Generator, nq: int, newest_state: int) -> bytes:
    kind = rng.integers(0, 7)
    newest_state = min(max(newest_state, 0), 2**32 - 1)  # the fuzzer's own states are heard too
    good = wire.TorqueCommand(time.time_ns(), newest_state, np.zeros(nq)).encode()
    if kind == 0:
        return bytes(rng.integers(0, 256, rng.integers(0, 80), dtype=np.uint8))
    if kind == 1:  # a byte or three flipped
        b = bytearray(good)
        for i in rng.integers(0, len(b), rng.integers(1, 4)):
            b[i] ^= int(rng.integers(1, 256))
        return bytes(b)
    if kind == 2:
        return good[: rng.integers(0, len(good))]
    if kind == 3:
        return wire.TorqueCommand(0, newest_state, np.zeros(nq + 2)).encode()
    if kind == 4:
        return wire.TorqueCommand(0, newest_state, np.full(nq, np.nan)).encode()
    if kind == 5:  # a state far in the future or long gone
        return wire.TorqueCommand(0, (newest_state + int(rng.choice([-500, 10**6]))) % 2**32, np.zeros(nq)).encode()
    return wire.TorqueCommand(0, newest_state, np.full(nq, 1e9)).encode()  # finite, huge: the plant clamps it


def test_signed_garbage_on_every_channel_crashes_nothing_and_is_counted(tmp_path):
    data = {**yaml.safe_load(CT.read_text()), "clock": "realtime", "duration_s": 3.0, "watchdog_ms": 500}
    sc = tmp_path / "s.yaml"
    sc.write_text(yaml.safe_dump(data))
    key = auth.new_key()
    key_file = auth.write_key_file(key, tmp_path / "run.key")
    port, plant_port = free_port(), free_port()
    ns = f"hil/fuzz_{port}"
    hub = open_session(port, hub=True)
    watch = Watch(key)
    subs = [hub.declare_subscriber(wire.key(ns, wire.STATUS), watch.on_status)]
    newest = [-1]
    subs.append(hub.declare_subscriber(wire.key(ns, wire.STATE),
                                       lambda s: newest.__setitem__(0, wire.seq_from_attachment(s.attachment.to_bytes()))))
    common = ["--scenario", str(sc), "--ns", ns, "--port", str(port), "--key-file", str(key_file)]
    logs = {n: open(tmp_path / f"{n}.log", "wb") for n in ("plant", "controller")}
    procs = {
        "plant": subprocess.Popen([sys.executable, "-m", "plant_sim", *common, "--listen-port", str(plant_port)],
                                  stdout=logs["plant"], stderr=subprocess.STDOUT),
        "controller": subprocess.Popen([sys.executable, "-m", "controller", *common, "--connect-port", str(plant_port)],
                                       stdout=logs["controller"], stderr=subprocess.STDOUT),
    }
    fuzz = open_session(port, connect_ports=(plant_port,))
    pubs = {ch: fuzz.declare_publisher(wire.key(ns, ch)) for ch in (wire.COMMAND, wire.STATE, wire.STATUS)}
    stop = threading.Event()
    sent = [0]

    def flood() -> None:
        rng = np.random.default_rng(7)
        seq = 0
        while not stop.is_set():
            ch = (wire.COMMAND, wire.COMMAND, wire.STATE, wire.STATUS)[rng.integers(0, 4)]
            payload = _garbage(rng, 3, newest[0]) if ch == wire.COMMAND else bytes(
                rng.integers(0, 256, rng.integers(0, 120), dtype=np.uint8))
            s = (seq, 2**32 + seq, 2**64 - 1)[rng.integers(0, 3)]
            pubs[ch].put(payload, attachment=auth.signed_attachment(key, wire.key(ns, ch), s, payload))
            seq += 1
            sent[0] += 1
            time.sleep(0.002)

    try:
        assert watch.wait(lambda: watch.meshed(vocab.NODES), 60), {n: (tmp_path / f"{n}.log").read_text() for n in logs}
        t = threading.Thread(target=flood, daemon=True)
        t.start()
        start = wire.Status(time.time_ns(), vocab.RUNNER, vocab.START, detail=wire.handshake_detail()).encode()
        hub.declare_publisher(wire.key(ns, wire.STATUS)).put(
            start, attachment=auth.signed_attachment(key, wire.key(ns, wire.STATUS), 0, start))
        assert watch.wait(lambda: watch.plant_end is not None, 60), (tmp_path / "plant.log").read_text()
        stop.set()
        t.join(5)
        stop_msg = wire.Status(time.time_ns(), vocab.RUNNER, vocab.STOP).encode()
        hub.declare_publisher(wire.key(ns, wire.STATUS)).put(
            stop_msg, attachment=auth.signed_attachment(key, wire.key(ns, wire.STATUS), 1, stop_msg))
        codes = {n: p.wait(20) for n, p in procs.items()}
    finally:
        stop.set()
        for p in procs.values():
            if p.poll() is None:
                p.kill()
        for f in logs.values():
            f.close()
        fuzz.close()
        hub.close()
    texts = {n: (tmp_path / f"{n}.log").read_text() for n in logs}
    assert sent[0] > 500
    for n, text in texts.items():
        assert "Traceback" not in text, f"{n} crashed:\n{text[-3000:]}"
    assert codes == {"plant": 0, "controller": 0}, texts
    final = vocab.FinalStatus.from_json(watch.plant_end.detail)
    assert watch.plant_end.state == vocab.FINISHED  # the real loop ran to the end through the flood
    assert final.commands_rejected > 100 and final.commands_applied > 0.9 * 300
