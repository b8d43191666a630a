"""docs/wire.md is a contract an outsider implements from the page alone: its byte examples must be the
encoder's bytes, its MAC example the MAC of harness.contract.auth, and the names it lists the vocabulary's.

The annotated dumps on the page are made by ``dump`` below (``python tests/test_wire_doc.py`` prints them);
``dump`` lays the fields out by itself and is held to ``encode()`` here, so the page cannot drift from the
codec, nor the annotations from the bytes.
"""

from __future__ import annotations

import re
import struct
import sys
from pathlib import Path

import numpy as np

from harness.contract import auth, wire
from harness.contract import vocabulary as vocab

PAGE = Path(__file__).resolve().parents[1] / "docs" / "wire.md"

# The page's examples: a serial_3r run at 100 Hz, lockstep, state 7 (plant time 70 ms) and its answer, and a
# controller's ready on the wall clock. Each is (heading on the page, message).
NS = "hil/run_0123456789ab"
EXAMPLES: list[tuple[str, object]] = [
    ("JointState: state 7 on NS/state", wire.JointState(
        70_000_000, ("joint1", "joint2", "joint3"), np.array([0.5, -0.25, 1.0]), np.array([0.0, 0.125, -1.5]),
        np.array([2.0, 10.5, -0.75]))),
    ("TorqueCommand: the answer to state 7 on NS/command", wire.TorqueCommand(
        70_000_000, 7, np.array([1.5, -2.25, 0.125]))),
    ("Reference: the reference of that step on NS/reference", wire.Reference(
        70_000_000, 7, np.array([0.5, -0.25, 1.0]), np.array([0.0, 0.25, 0.0]), np.array([-1.0, 0.0, 0.5]),
        np.array([0.5, 0.25, 0.0]))),
    ("Estimate: an estimate without a predicted state on NS/estimate", wire.Estimate(
        70_000_000, 7, np.array([0.0, 0.5, -0.5]), np.zeros(0), 0.0009765625, "ok", plan_delay_s=0.0)),
    ("Event: a plant's watchdog on NS/event", wire.Event(2_500_000_000, vocab.PLANT, vocab.WATCHDOG, vocab.ERROR, "")),
    ("Status: a controller's ready on NS/status", wire.Status(
        1_766_500_000_123_456_789, vocab.CONTROLLER, vocab.READY, detail=wire.handshake_detail([vocab.PLANT]))),
]
EXAMPLE_KEY = bytes(range(32))  # the run key of the attachment example: 00 01 02 .. 1f
ATTACHMENT_HEADING = "Attachment: the TorqueCommand above, seq 7"
ATTACHMENT_SEQ = 7

_NAMES = {"stamp_ns": "header.stamp", "frame_id": "header.frame_id"}
BYTES_PER_LINE = 8


def _lines(at: int, data: bytes, what: str) -> list[str]:
    """``at`` ``data`` ``what``, BYTES_PER_LINE bytes a line (the annotation on the first)."""
    out = []
    for i in range(0, max(len(data), 1), BYTES_PER_LINE):
        chunk = " ".join(f"{b:02x}" for b in data[i:i + BYTES_PER_LINE])
        out.append(f"{at + i:04x}  {chunk:<{3 * BYTES_PER_LINE - 1}}  {what if i == 0 else ''}".rstrip())
    return out


def dump(msg) -> str:
    """The message's XCDR1 bytes, one field a line, with the padding shown where alignment puts it."""
    rows: list[str] = _lines(0, b"\x00\x01\x00\x00", "encapsulation: CDR, little endian, options 0")
    buf = bytearray(b"\x00\x01\x00\x00")

    def put(data: bytes, what: str, align: int = 1) -> None:
        pad = (-(len(buf) - 4)) % align  # alignment counts from the byte after the encapsulation
        if pad:
            rows.extend(_lines(len(buf), b"\x00" * pad, f"padding: the next field aligns to {align}"))
            buf.extend(b"\x00" * pad)
        rows.extend(_lines(len(buf), data, what))
        buf.extend(data)

    def string(name: str, s: str) -> None:
        b = s.encode()
        put(struct.pack("<I", len(b) + 1), f"{name}: length {len(b) + 1} (with the NUL)", 4)
        put(b + b"\x00", f"{name} = {s!r} and its NUL" if s else f"{name} = '': the NUL alone")

    for kind, attr in type(msg).LAYOUT.fields:
        v, name = getattr(msg, attr), _NAMES.get(attr, attr)
        if kind == wire.STAMP:
            sec, nsec = divmod(v, 1_000_000_000)
            put(struct.pack("<I", sec), f"{name}.sec = {sec}", 4)
            put(struct.pack("<I", nsec), f"{name}.nanosec = {nsec}", 4)
        elif kind == wire.STRING:
            string(name, v)
        elif kind == wire.STRINGS:
            put(struct.pack("<I", len(v)), f"{name}: {len(v)} strings", 4)
            for i, s in enumerate(v):
                string(f"{name}[{i}]", s)
        elif kind == wire.U32:
            put(struct.pack("<I", v), f"{name} = {v}", 4)
        elif kind == wire.I64:
            put(struct.pack("<q", v), f"{name} = {v}", 8)
        elif kind == wire.F64:
            put(struct.pack("<d", v), f"{name} = {v!r}", 8)
        elif kind == wire.F64S:
            put(struct.pack("<I", len(v)), f"{name}: {len(v)} values" + ("" if len(v) else " (empty: no padding, "
                                                                          "no values)"), 4)
            for i, x in enumerate(v):
                put(struct.pack("<d", x), f"{name}[{i}] = {float(x)!r}", 8)
        elif kind == wire.F64N:
            for axis, x in zip("xyz", v):
                put(struct.pack("<d", x), f"{name}.{axis} = {float(x)!r}", 8)
        else:
            raise AssertionError(f"no annotation for field kind {kind}")
    rows.append(f"({len(buf)} bytes; no padding after the last field)")
    assert bytes(buf) == msg.encode(), f"dump() disagrees with the encoder for {type(msg).__name__}"
    return "\n".join(rows)


def attachment_dump(key: bytes, key_expr: str, seq: int, payload: bytes) -> str:
    att = auth.signed_attachment(key, key_expr, seq, payload)
    return "\n".join([*_lines(0, att[:8], f"seq = {seq} (uint64, little endian)"),
                      *_lines(8, att[8:], f"HMAC-SHA256(key, {key_expr!r} || seq || payload)[:16]")])


def page_blocks() -> dict[str, str]:
    """Each ``### heading`` of the page and the first fenced block under it."""
    blocks: dict[str, str] = {}
    heading, fenced = None, None
    for line in PAGE.read_text().splitlines():
        if fenced is not None:
            if line.startswith("```"):
                blocks.setdefault(heading, "\n".join(fenced))
                fenced = None
            else:
                fenced.append(line)
        elif line.startswith("```"):
            fenced = []
        elif line.startswith("#"):
            heading = line.lstrip("#").strip().strip("`")
    return blocks


def hex_bytes(block: str) -> bytes:
    """The bytes of an annotated dump: the hex pairs between each line's offset and its annotation."""
    out = bytearray()
    for line in block.splitlines():
        m = re.match(r"^([0-9a-f]{4})  ((?:[0-9a-f]{2} ?)+)", line)
        if m:
            assert int(m.group(1), 16) == len(out), f"offset {m.group(1)} where byte {len(out)} is: {line!r}"
            out += bytes.fromhex(m.group(2))
    return bytes(out)


def test_every_hex_dump_on_the_page_is_the_encoders_bytes():
    blocks = page_blocks()
    for heading, msg in EXAMPLES:
        assert heading in blocks, f"docs/wire.md has no section {heading!r}"
        assert hex_bytes(blocks[heading]) == msg.encode(), f"{heading}: the page's bytes are not the encoder's"
        assert blocks[heading] == dump(msg), f"{heading}: regenerate it with python tests/test_wire_doc.py"


def test_the_pages_attachment_is_the_mac_of_the_example_key():
    blocks = page_blocks()
    command = next(m for _h, m in EXAMPLES if isinstance(m, wire.TorqueCommand))
    key_expr = wire.key(NS, wire.COMMAND)
    att = hex_bytes(blocks[ATTACHMENT_HEADING])
    assert att == auth.signed_attachment(EXAMPLE_KEY, key_expr, ATTACHMENT_SEQ, command.encode())
    assert auth.verify(EXAMPLE_KEY, key_expr, command.encode(), att) == ATTACHMENT_SEQ
    assert blocks[ATTACHMENT_HEADING] == attachment_dump(EXAMPLE_KEY, key_expr, ATTACHMENT_SEQ, command.encode())
    assert bytes.fromhex(blocks["The example key"].replace(" ", "").replace("\n", "")) == EXAMPLE_KEY


def _listed(section: str) -> set[str]:
    """The backquoted names in the first column of the table under ``section``."""
    text = PAGE.read_text()
    body = text.split(f"### {section}\n", 1)[1].split("\n#", 1)[0]
    return {m.group(1) for m in re.finditer(r"^\| `([a-z_]+)` \|", body, re.M)}


def test_the_names_the_page_lists_are_the_vocabularys():
    states = {vocab.READY, vocab.START, vocab.RUNNING, vocab.FINISHED, vocab.ABORTED, vocab.STOP}
    nodes = {*vocab.NODES, vocab.RUNNER}
    not_kinds = nodes | states | set(vocab.SEVERITIES) | {vocab.INTERRUPTED, vocab.REFUSED}
    kinds = {v for k, v in vars(vocab).items() if k.isupper() and isinstance(v, str)} - not_kinds
    assert _listed("Node names") == nodes
    assert _listed("Lifecycle states") == states
    assert _listed("Severities") == set(vocab.SEVERITIES)
    assert _listed("Event kinds") == kinds, "docs/wire.md's event kinds are not harness.contract.vocabulary's"


def test_the_page_names_every_setting_a_controller_must_know():
    text = PAGE.read_text()
    for word in ("lockstep_timeout_s", "watchdog_ms", "HOLD_DAMPING", "Unix epoch", "--key-fd", "0600"):
        assert word in text, f"docs/wire.md does not say {word}"


if __name__ == "__main__":  # the page's blocks, to paste after a change of the wire
    for heading, msg in EXAMPLES:
        print(f"### {heading}\n\n```text\n{dump(msg)}\n```\n")
    cmd = next(m for _h, m in EXAMPLES if isinstance(m, wire.TorqueCommand))
    print(f"### The example key\n\n```text\n{' '.join(f'{b:02x}' for b in EXAMPLE_KEY)}\n```\n")
    print(f"### {ATTACHMENT_HEADING}\n\n```text\n"
          f"{attachment_dump(EXAMPLE_KEY, wire.key(NS, wire.COMMAND), ATTACHMENT_SEQ, cmd.encode())}\n```")
    sys.exit(0)
