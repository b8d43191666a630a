"""A stranger floods a live run: unkeyed messages of every size, on every key of the run (each wire channel and
the batches of records), from the first state to the last. Nothing of what it sends may make the plant, the
recorder or a batch fail: the run completes, is scored and sealed, and the stranger is counted (rule
``refused`` fails on it) without anything of its bytes in the log. Lockstep (records in batches, where the
plant hands the refused commands to the recorder) and realtime (the recorder hears everything live)."""

from __future__ import annotations

import re
import tempfile
import threading
import time
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from conftest import ROOT
from harness.contract import vocabulary as vocab
from harness.contract import wire
from harness.evaluate.checks import plant_final_status
from harness.evaluate.results import harness_problems
from harness.log.reader import read_log
from harness.run.runner import run_scenario
from harness.run.warm import wait_listening
from harness.transport.session import open_session

CT = ROOT / "scenarios" / "computed_torque.yaml"
# Zenoh's own limit is 1 GiB per message (transport.link.rx.max_message_size); past the record format's 16-bit
# and into the megabytes shows the same handling at a cost a test suite can pay on a shared machine
MAX_BYTES = 4 * 1024 * 1024
SIZES = st.one_of(st.integers(0, 64), st.integers(65_530, 65_545), st.integers(70_000, 70_100),
                  st.integers(0, MAX_BYTES))
# (key, payload size, attachment size or None for none at all), after the command whose 70 KB attachment (an
# 8-byte seq and zeros) ended lockstep runs, which every flood sends: it reaches the plant and the recorder
FIRST = (wire.COMMAND, 64, 70_000)
MESSAGES = st.lists(st.tuples(st.sampled_from(wire.KEYS), SIZES, st.one_of(st.none(), SIZES)), min_size=4,
                    max_size=12).map(lambda drawn: [FIRST, *drawn])


class _Running:
    """For ``wait_listening``: the plant it waits for is the runner's to watch."""

    @staticmethod
    def poll() -> None:
        return None


def _stranger(ns: str, port: int, plant_port: int, messages: list[tuple[str, int, int | None]],
              stop: threading.Event, sent: list[int]) -> None:
    """Linked to the runner and to the plant once it listens; puts ``messages`` over and over until ``stop``,
    from the moment the plant's subscription is known here (what is put then reaches it)."""
    wait_listening(plant_port, _Running(), 30.0)
    session = open_session(port, connect_ports=(plant_port,))
    try:
        pubs = {c: session.declare_publisher(wire.key(ns, c)) for c in wire.KEYS}
        deadline = time.monotonic() + 20
        while not pubs[wire.COMMAND].matching_status.matching and time.monotonic() < deadline and not stop.is_set():
            time.sleep(0.005)
        seq = 0
        while not stop.is_set():
            for channel, size, att_size in messages:
                att = None if att_size is None else (seq.to_bytes(8, "little") + bytes(att_size))[:att_size]
                pubs[channel].put(bytes(size), attachment=att)
                seq += 1
                sent[0] += 1
                if stop.wait(0.002):
                    break
    finally:
        session.close()


def _flood(messages: list[tuple[str, int, int | None]], stop: threading.Event, sent: list[int], errors: list[str]):
    """The ``say`` of a run that starts a stranger on its namespace as soon as the runner names it."""
    def say(line: str) -> None:
        m = re.search(r" on (hil/\S+) via tcp/127\.0\.0\.1:(\d+) \(plant: tcp/127\.0\.0\.1:(\d+)\)", line)
        if m is None:
            return

        def run() -> None:
            try:
                _stranger(m.group(1), int(m.group(2)), int(m.group(3)), messages, stop, sent)
            except Exception as exc:  # a stranger that could not flood proves nothing: the test says so
                errors.append(repr(exc))

        threading.Thread(target=run, daemon=True).start()

    return say


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_a_flood_of_foreign_messages_of_any_size_is_counted_and_the_run_still_scores(clock):
    # a live run per example: no shrinking (minutes), the failing example as drawn is the report
    @settings(max_examples=2, deadline=None, derandomize=True, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(MESSAGES)
    def one_run(messages):
        with tempfile.TemporaryDirectory(prefix="hil-flood-") as tmp:
            # lockstep runs ~15x real time: 30 s of it lasts about as long as 3 s of realtime, long enough for
            # the stranger to link up and flood (3 s could end before its first put on a loaded machine)
            duration = 3.0 if clock == "realtime" else 30.0
            data = {**yaml.safe_load(CT.read_text()), "clock": clock, "duration_s": duration, "watchdog_ms": 200}
            sc = Path(tmp) / "s.yaml"
            sc.write_text(yaml.safe_dump(data))
            stop, sent, errors = threading.Event(), [0], []
            try:
                r = run_scenario(sc, out=Path(tmp) / "runs", say=_flood(messages, stop, sent, errors))
            finally:
                stop.set()
            logs = {n: (r.run_dir / f"{n}.log").read_text() for n in ("plant", "controller")}
            assert not harness_problems(r.problems), (r.problems, logs)
            for name, text in logs.items():
                assert "Traceback" not in text, f"{name}:\n{text[-3000:]}"
            assert r.outcome == vocab.FINISHED, r.problems
            assert sent[0] > 0 and not errors, errors
            log = read_log(r.log_path)  # scored and sealed: every tool reads it
            assert "seal" in log.metadata and r.metrics
            assert len(log.states) == r.scenario.n_steps
            assert len(log.commands) >= r.scenario.n_steps - 2  # the controller's answers all went through
            refused = next(c for c in r.checks if c.name == "refused")
            final = plant_final_status(log)
            heard = int(log.metadata["recorder"]["samples_unauthenticated"])
            assert heard + final.commands_unauthenticated > 0 and refused.verdict == "fail", refused
            assert not log.undecodable, log.undecodable  # nothing of the stranger's (zeros) is in the log
            time.sleep(0.2)  # the stranger's session closes before the next run opens its ports

    one_run()
