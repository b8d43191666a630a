"""``hil info``: a one-screen, plain-text summary of any run log.

Reads only what it shows: the summary section (channels, counts, times), the
metadata and attachments, the events and the first state (for a time origin).
An incomplete log (recorder killed) is salvaged into a temporary file first
and described with a warning, so ``info`` works on exactly the files where it
is needed most.
"""

from __future__ import annotations

import datetime as _dt
import json
import tempfile
import textwrap
from dataclasses import dataclass
from pathlib import Path

from mcap.reader import SeekingReader

from harness.contract import vocabulary as vocab
from harness.contract import wire
from harness.contract.errors import LogError
from harness.log.integrity import diagnose
from harness.log.reader import channels_of

MAX_EVENTS = 8
WIDTH = 100


@dataclass
class Description:
    """What ``hil info`` prints, and the damage it found (None for a sound log: the CLI exits 2 otherwise)."""

    text: str
    damage: str | None = None

    def __str__(self) -> str:
        return self.text


def describe(path: str | Path) -> Description:
    """A summary of any log; a damaged one (cut short, a chunk failing its CRC, a broken index) is summarised
    from what ``hil recover`` salvages, under a warning that names the damage, as check and replay name it."""
    path = Path(path)
    damage = diagnose(path)  # LogError when there is no log at all: no such file, not an MCAP
    if damage is not None:
        return _describe_damaged(path, damage)
    try:
        with open(path, "rb") as f:
            return Description(_describe(path, f))
    except LogError:
        raise
    except Exception as exc:
        raise LogError(f"{path}: unreadable MCAP ({type(exc).__name__}: {exc}); try: hil recover {path}") from exc


def _describe_damaged(path: Path, damage: str) -> Description:
    from harness.log.recover import recover

    with tempfile.TemporaryDirectory() as tmp:
        fixed = Path(tmp) / "recovered.mcap"
        try:
            rs = recover(path, fixed)
        except ValueError as exc:
            raise LogError(str(exc)) from exc
        with open(fixed, "rb") as f:
            body = _describe(path, f)
    lost = f"{rs.bytes_lost} bytes at the end are lost" if not rs.complete else "the end is intact"
    bad = f", {rs.chunks_corrupt} chunk(s) fail their CRC" if rs.chunks_corrupt else ""
    warn = (f"WARNING: {path} is damaged: {damage}{bad}; shown is what is readable, "
            f"{lost}. Make a valid copy with: hil recover {path}")
    return Description("\n".join(textwrap.wrap(warn, WIDTH)) + "\n" + body, damage)


def _short(value: str, n: int = 48) -> str:
    if "\n" in value.strip():
        return f"<{value.count(chr(10)) + 1} lines>"
    return value if len(value) <= n else value[: n - 3] + "..."


def _wall(ns: int) -> str:
    return _dt.datetime.fromtimestamp(ns / 1e9).isoformat(sep=" ", timespec="milliseconds")


def _describe(path: Path, f) -> str:
    reader = SeekingReader(f, validate_crcs=True)
    header = reader.get_header()
    summary = reader.get_summary()
    if summary is None:
        raise LogError(f"{path}: MCAP file without a summary section; try: hil recover {path}")
    st = summary.statistics
    size = path.stat().st_size
    out = [f"{path}  ({size / 1e6:.2f} MB, profile {header.profile or '-'}, written by {header.library or '?'})"]

    if st and st.message_count:
        span = (st.message_end_time - st.message_start_time) / 1e9
        out.append(f"duration {span:.3f} s of log time, {_wall(st.message_start_time)} .. {_wall(st.message_end_time)}; "
                   f"{st.message_count} messages in {st.chunk_count} chunks")
    else:
        out.append("no messages")

    out.append("channels:")
    infos = channels_of(summary)
    width = max((len(c.topic) for c in infos), default=10)
    for c in infos:
        out.append(f"  {c.topic:<{width}}  {c.schema or '(no schema)':<28} {c.count:>8}")
    event_topics = [c.topic for c in infos if c.channel == wire.EVENT]
    state_topics = [c.topic for c in infos if c.channel == wire.STATE]

    metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    shown = {k: v for k, v in metadata.items() if k != "metrics"}
    if shown:
        out.append("metadata:")
        for name, kv in shown.items():
            text = f"{name}: " + ", ".join(f"{k}={_short(v)}" for k, v in kv.items())
            out.extend(textwrap.wrap(text, WIDTH, initial_indent="  ", subsequent_indent="      "))
    atts = summary.attachment_indexes
    if atts:
        out.append("attachments: " + ", ".join(f"{a.name} ({a.media_type}, {a.data_size} B)" for a in atts))

    metrics, source = metadata.get("metrics"), "log metadata"
    side = path.parent / "metrics.json"
    if not metrics and side.is_file():
        try:
            metrics, source = {k: str(v) for k, v in json.loads(side.read_text()).items()}, side.name
        except (ValueError, AttributeError):
            metrics = None
    if metrics:
        out.append(f"metrics (from {source}):")
        items = [f"{k}={_num(v)}" for k, v in metrics.items()]
        out.extend(textwrap.wrap(", ".join(items), WIDTH, initial_indent="  ", subsequent_indent="  "))
    else:
        out.append("metrics: none stored in the log (score it with the runner)")

    t0 = None
    if state_topics:
        for _s, _c, m in reader.iter_messages(topics=state_topics[:1]):
            t0 = wire.decode(wire.STATE, m.data).stamp_ns
            break
    events = []
    if event_topics:
        for _s, _c, m in reader.iter_messages(topics=event_topics):
            try:
                events.append(wire.decode(wire.EVENT, m.data))
            except wire.WireError:
                continue
    if events:
        by_sev = {s: sum(e.severity == s for e in events) for s in vocab.SEVERITIES}
        out.append(f"events: {len(events)} ({', '.join(f'{n} {s}' for s, n in by_sev.items() if n)})"
                   + (f", first {MAX_EVENTS}:" if len(events) > MAX_EVENTS else ":"))
        for e in events[:MAX_EVENTS]:
            when = f"t={(e.stamp_ns - t0) / 1e9:8.3f} s" if t0 is not None else f"stamp {e.stamp_ns}"
            line = f"  {when}  {e.severity:<5} {e.source}/{e.kind}" + (f": {e.detail}" if e.detail else "")
            out.append(_short(line, WIDTH))
    else:
        out.append("events: none")
    return "\n".join(out)


def _num(v: str) -> str:
    try:
        x = float(v)
    except ValueError:
        return _short(v, 24)
    return v if x.is_integer() and "." not in v else f"{x:.4g}"
