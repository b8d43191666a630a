"""The wire codec: round trips, and byte equality with the standard ROS 2 CDR tools."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

from harness.contract import wire

floats = st.floats(allow_nan=False, allow_infinity=True, width=64)
vec = st.lists(floats, min_size=0, max_size=8).map(lambda v: np.array(v, dtype=float))
vec3 = st.lists(st.floats(allow_nan=False, width=64), min_size=3, max_size=3).map(np.array)
text = st.text(max_size=20)
stamp = st.integers(min_value=0, max_value=2**32 * 10**9 - 1)
u32 = st.integers(min_value=0, max_value=2**32 - 1)

messages = st.one_of(
    st.builds(wire.JointState, stamp, st.lists(text, max_size=7).map(tuple), vec, vec, vec, text),
    st.builds(wire.TorqueCommand, stamp, u32, vec, text),
    st.builds(wire.Reference, stamp, u32, vec, vec, vec, vec3, text),
    st.builds(wire.Estimate, stamp, u32, vec, vec, st.floats(allow_nan=False, width=64), text, text),
    st.builds(wire.Event, stamp, text, text, text, text, text),
    st.builds(wire.Status, stamp, text, text, u32, u32, st.integers(-(2**63), 2**63 - 1), text, text),
)


def _same(a, b) -> bool:
    for k, v in vars(a).items():
        w = getattr(b, k)
        if isinstance(v, np.ndarray):
            if not np.array_equal(v, w):
                return False
        elif tuple(v) != tuple(w) if isinstance(v, tuple) else v != w:
            return False
    return True


def _as_ros(msg) -> dict:
    """The message as the dict mcap-ros2-support's encoder takes."""
    d = {k: (v.tolist() if isinstance(v, np.ndarray) else list(v) if isinstance(v, tuple) else v)
         for k, v in vars(msg).items() if k not in ("stamp_ns", "frame_id")}
    sec, nsec = divmod(msg.stamp_ns, 10**9)
    d["header"] = {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": msg.frame_id}
    if "ee_position" in d:
        x, y, z = d["ee_position"]
        d["ee_position"] = {"x": x, "y": y, "z": z}
    return d


@settings(max_examples=200, deadline=None)
@given(messages)
def test_round_trip(msg):
    back = type(msg).decode(msg.encode())
    assert _same(msg, back)


@settings(max_examples=100, deadline=None)
@given(messages)
def test_bytes_equal_standard_encoder_and_decode_with_standard_decoder(msg):
    schema = msg.SCHEMA
    enc = serialize_dynamic(schema, wire.SCHEMAS[schema])[schema]
    assert enc(_as_ros(msg)) == msg.encode()
    dec = generate_dynamic(schema, wire.SCHEMAS[schema])[schema](msg.encode())
    assert dec.header.stamp.sec * 10**9 + dec.header.stamp.nanosec == msg.stamp_ns


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(list(wire.CHANNEL_TYPES)), st.binary(max_size=64))
def test_garbage_is_a_wire_error_not_a_crash(channel, data):
    try:
        wire.decode(channel, data)
    except wire.WireError:
        pass


@settings(max_examples=300, deadline=None)
@given(messages, st.data())
def test_every_decoder_raises_only_the_wire_error_on_mutated_messages(msg, data):
    raw = bytearray(msg.encode())
    how = data.draw(st.sampled_from(["flip", "cut", "insert", "garbage"]))
    if how == "flip":
        for _ in range(data.draw(st.integers(1, 4))):
            i = data.draw(st.integers(0, len(raw) - 1))
            raw[i] = data.draw(st.integers(0, 255))
    elif how == "cut":
        raw = raw[:data.draw(st.integers(0, len(raw) - 1))]
    elif how == "insert":
        i = data.draw(st.integers(0, len(raw)))
        raw[i:i] = data.draw(st.binary(min_size=1, max_size=8))
    else:
        raw = bytearray(data.draw(st.binary(max_size=96)))
    for cls in set(wire.CHANNEL_TYPES.values()):  # the direct decoders too, not only wire.decode
        try:
            cls.decode(bytes(raw))
        except wire.WireError:
            pass


def test_invalid_utf8_and_out_of_range_values_are_wire_errors():
    good = wire.TorqueCommand(5, 1, np.ones(3), frame_id="ok").encode()
    bad = good.replace(b"ok\x00", b"\xff\xfe\x00")
    with pytest.raises(wire.WireError, match="not UTF-8"):
        wire.TorqueCommand.decode(bad)
    with pytest.raises(wire.WireError, match="uint32"):
        wire.Status(0, "plant", "running", applied_command_seq=2**32).encode()


def test_truncated_payload_names_the_channel():
    b = wire.TorqueCommand(5, 1, np.ones(7)).encode()
    with pytest.raises(wire.WireError, match="command: payload truncated"):
        wire.decode(wire.COMMAND, b[:-3])


def test_keys_and_attachment():
    assert wire.key("hil/arm", wire.STATE) == "hil/arm/state"
    assert wire.channel_of("hil/arm", "hil/arm/command") == wire.COMMAND
    assert wire.channel_of("hil/arm", "other/command") is None
    with pytest.raises(ValueError, match="unknown channel"):
        wire.key("hil/arm", "torques")
    assert wire.seq_from_attachment(wire.seq_attachment(2**40 + 3)) == 2**40 + 3
    assert wire.seq_from_attachment(b"abc") is None


def _numbers(layout, msg, data) -> dict:
    """New values for every number of ``msg`` (its stamp, integers, floats and arrays' values), its shape kept."""
    draw = {wire.STAMP: stamp, wire.U32: u32, wire.I64: st.integers(-(2**63), 2**63 - 1),
            wire.F64: st.floats(width=64)}
    out = {}
    for kind, attr in layout.fields:
        if kind in draw:
            out[attr] = data.draw(draw[kind])
        elif kind in (wire.F64S, wire.F64N):
            n = len(getattr(msg, attr))
            out[attr] = np.array(data.draw(st.lists(st.floats(width=64), min_size=n, max_size=n)), dtype=float)
    return out


def _decoded(layout, cls, raw, field_by_field: bool = False):
    """What a decoder made of ``raw`` (the layout's, or its field-by-field one): the message's field-by-field
    bytes, or the error."""
    try:
        return layout.write(layout.read(cls, raw) if field_by_field else layout.decode(cls, raw))[0]
    except wire.WireError as exc:
        return f"WireError: {exc}"


@settings(max_examples=300, deadline=None)
@given(messages, st.data())
def test_a_shapes_template_codes_like_the_field_by_field_codec(msg, data):
    """The template of a message's shape, learned from one message, encodes another of that shape (other
    numbers: NaN, infinities, the integer range's ends) to the field-by-field codec's bytes and decodes them
    to the same message; bytes changed anywhere (numbers, lengths, strings, padding) decode as the
    field-by-field decoder decodes them, or fail as it fails."""
    cls, base = type(msg), type(msg).LAYOUT
    layout = wire._Layout(base.fields, base.fixed_counts, base.optional_tail)  # a fresh cache of shapes
    assert layout.encode(msg) == layout.write(msg)[0]
    assert len(layout.templates) == 1, "the shape was not learned: the template path is not under test"
    other = dataclasses.replace(msg, **_numbers(layout, msg, data))
    raw = layout.encode(other)
    assert raw == layout.write(other)[0]
    assert _decoded(layout, cls, raw) == raw
    back = layout.decode(cls, raw)
    assert all(type(getattr(back, a)) is type(getattr(layout.read(cls, raw), a)) for _, a in layout.fields)
    mutated = bytearray(raw)
    for _ in range(data.draw(st.integers(1, 3))):
        mutated[data.draw(st.integers(0, len(mutated) - 1))] = data.draw(st.integers(0, 255))
    assert _decoded(layout, cls, bytes(mutated)) == _decoded(layout, cls, bytes(mutated), field_by_field=True)
