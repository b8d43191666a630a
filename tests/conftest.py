"""Shared fixtures: hand-written run logs, laid out the way the recorder lays them out."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.writer import Writer

from harness.contract import wire
from harness.contract.scenario import Scenario

ROOT = Path(__file__).resolve().parent.parent


def write_wire_log(path: Path, items: list[tuple], ns: str = "hil/arm", metadata: dict[str, dict[str, str]] | None = None,
                   scenario: Scenario | None = None) -> Path:
    """An MCAP log of wire messages: ``items`` are (channel, seq, message) or (channel, seq, message, log_time_ns)
    in log order (log time defaults to 1000 + the row number); ``scenario`` becomes the effective-scenario metadata."""
    meta = dict(metadata or {})
    if scenario is not None:
        meta["scenario"] = {"effective": json.dumps(scenario.model_dump(mode="json"))}
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="tests")
        for name, data in meta.items():
            w.add_metadata(name, data)
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        for i, (ch, seq, msg, *log_time) in enumerate(items):
            if ch not in channels:
                if msg.SCHEMA not in schemas:
                    schemas[msg.SCHEMA] = w.register_schema(msg.SCHEMA, "ros2msg", wire.SCHEMAS[msg.SCHEMA].encode())
                channels[ch] = w.register_channel(f"/{ns}/{ch}", "cdr", schemas[msg.SCHEMA])
            w.add_message(channels[ch], log_time=log_time[0] if log_time else 1_000 + i, data=msg.encode(),
                          publish_time=msg.stamp_ns, sequence=seq)
        w.finish()
    return path


@pytest.fixture
def wire_log():
    """``write_wire_log`` as a fixture."""
    return write_wire_log
