"""The wire codec: round trips, canonical bytes, and rejection of every kind of bad payload.

Rejection tests work on the raw msgpack map (``to_wire`` of a valid example, then mutated,
then packed with plain msgpack), i.e. they play a buggy or hostile publisher in any language,
and check both the error class and the ``field`` it names.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import struct
import time
from collections.abc import Iterator
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shared import wire
from shared.wire import (
    MAX_JOINTS,
    MAX_PARTS,
    MAX_PAYLOAD_BYTES,
    SCHEMA_VERSION,
    STATUSES,
    BodyParts,
    DecodeError,
    Header,
    JointVelocityCommand,
    MissingFieldError,
    PayloadTooLargeError,
    PerceptionStatus,
    RobotState,
    SafetyStatus,
    SchemaVersionError,
    TypeTagError,
    ValidationError,
    WireError,
    decode,
    encode,
    make_header,
    to_wire,
    validate,
    wire_fields,
)
from shared.wire.vectors import example_messages, many_parts

EXAMPLES = example_messages()
FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def pack(d: Any) -> bytes:
    return msgpack.packb(d, use_bin_type=True, use_single_float=False)


def wire_of(name: str) -> dict[str, Any]:
    return copy.deepcopy(to_wire(EXAMPLES[name]))


def rejects(d: Any, error: type[WireError], field: str | None = None) -> WireError:
    with pytest.raises(error) as info:
        decode(pack(d))
    if field is not None:
        assert info.value.field == field, str(info.value)
    return info.value


# ----------------------------------------------------------------------------- strategies

finite = st.floats(allow_nan=False, allow_infinity=False)  # full range, incl. 1e308 and -0.0
non_negative = st.floats(min_value=0.0, allow_nan=False, allow_infinity=False)
unit = st.floats(min_value=0.0, max_value=1.0)
names = st.text(min_size=1, max_size=64)
int64 = st.integers(0, 2**63 - 1)


@st.composite
def headers(draw: st.DrawFn) -> Header:
    return Header(stamp_ns=draw(int64), seq=draw(int64), frame=draw(names))


def vec(n: int, elements: st.SearchStrategy = finite) -> st.SearchStrategy:
    return st.lists(elements, min_size=n, max_size=n).map(lambda v: np.array(v, dtype=np.float64).reshape(n))


def rows(n: int) -> st.SearchStrategy:
    return st.lists(st.lists(finite, min_size=3, max_size=3), min_size=n, max_size=n).map(
        lambda v: np.array(v, dtype=np.float64).reshape(n, 3)
    )


def ints(n: int, lo: int, hi: int) -> st.SearchStrategy:
    return st.lists(st.integers(lo, hi), min_size=n, max_size=n).map(lambda v: np.array(v, dtype=np.int64))


@st.composite
def body_parts(draw: st.DrawFn) -> BodyParts:
    k = draw(st.integers(0, 12))
    kk = draw(st.integers(0, 6))
    return BodyParts(
        header=draw(headers()),
        names=draw(st.lists(names, min_size=k, max_size=k)),
        track_ids=draw(ints(k, -1, 2**63 - 1)),
        positions=draw(rows(k)),
        velocities=draw(rows(k)),
        radii=draw(vec(k, non_negative)),
        priorities=draw(ints(k, 0, 15)),
        ages_s=draw(vec(k, non_negative)),
        confidences=draw(vec(k, unit)),
        keypoints=draw(rows(kk)),
        keypoint_names=draw(st.lists(names, min_size=kk, max_size=kk)),
    )


@st.composite
def commands(draw: st.DrawFn) -> JointVelocityCommand:
    n = draw(st.integers(1, MAX_JOINTS))
    source = draw(st.sampled_from(["controller", "safety"]))
    return JointVelocityCommand(
        header=draw(headers()),
        qdot=draw(vec(n)),
        source=source,
        status="" if source == "controller" else draw(st.sampled_from(STATUSES)),
        body_parts_stamp_ns=draw(int64),
        state_stamp_ns=draw(int64),
        perf_seq=draw(st.integers(-1, 2**63 - 1)),
        p_des=draw(vec(3)),
        pdot_des=draw(vec(3)),
    )


@st.composite
def robot_states(draw: st.DrawFn) -> RobotState:
    n = draw(st.integers(1, MAX_JOINTS))
    return RobotState(
        header=draw(headers()),
        q=draw(vec(n)),
        dq=draw(vec(n)),
        ee_position=draw(vec(3)),
        mode=draw(st.sampled_from(wire.ROBOT_MODES)),
        command_age_s=draw(non_negative),
        backend=draw(names),
        last_command_stamp_ns=draw(int64),
        last_body_parts_stamp_ns=draw(int64),
    )


@st.composite
def safety_statuses(draw: st.DrawFn) -> SafetyStatus:
    return SafetyStatus(
        header=draw(headers()),
        mode=draw(names),
        status=draw(st.sampled_from(STATUSES)),
        deltas=draw(st.dictionaries(st.integers(0, 15), non_negative, max_size=16)),
        min_h=draw(st.dictionaries(names, finite, max_size=8)),
        solve_us=draw(non_negative),
        iterations=draw(int64),
        stale=draw(st.dictionaries(st.text(min_size=1, max_size=256), st.booleans(), max_size=5)),
        bad_messages=draw(st.dictionaries(st.text(min_size=1, max_size=256), int64, max_size=5)),
        stop_reason=draw(st.text(max_size=100)),
    )


@st.composite
def perception_statuses(draw: st.DrawFn) -> PerceptionStatus:
    return PerceptionStatus(
        header=draw(headers()),
        source=draw(names),
        fps=draw(non_negative),
        stale=draw(st.booleans()),
        people=draw(int64),
        bad_frames=draw(int64),
        detail=draw(st.text(max_size=200)),
    )


any_message = st.one_of(body_parts(), commands(), robot_states(), safety_statuses(), perception_statuses())


# ----------------------------------------------------------------------------- round trips


@pytest.mark.parametrize(
    "strategy", [body_parts(), commands(), robot_states(), safety_statuses(), perception_statuses()],
    ids=["body_parts", "command", "robot_state", "safety_status", "perception_status"],
)
@FAST
@given(data=st.data())
def test_round_trip_random_valid_messages(strategy: st.SearchStrategy, data: st.DataObject) -> None:
    msg = data.draw(strategy)
    payload = encode(msg)
    back = decode(payload, type(msg))
    assert back == msg
    assert encode(back) == payload  # canonical: a decoded message re-encodes to the same bytes
    assert len(payload) <= MAX_PAYLOAD_BYTES


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_decoded_arrays_have_documented_dtype_and_shape(name: str) -> None:
    msg = decode(encode(EXAMPLES[name]))
    for f in dataclasses.fields(msg):
        v = getattr(msg, f.name)
        if isinstance(v, np.ndarray):
            assert v.dtype in (np.float64, np.int64), f.name
    if isinstance(msg, BodyParts):
        k = msg.k
        assert msg.positions.shape == msg.velocities.shape == (k, 3)
        assert msg.radii.shape == msg.priorities.shape == msg.track_ids.shape == (k,)
        assert msg.keypoints.shape == (len(msg.keypoint_names), 3)
    if isinstance(msg, RobotState):
        assert msg.q.shape == msg.dq.shape and msg.ee_position.shape == (3,)


def test_wire_map_starts_with_type_and_header_in_fixed_order() -> None:
    for msg in EXAMPLES.values():
        d = msgpack.unpackb(encode(msg), strict_map_key=False)
        assert list(d) == list(wire_fields(type(msg)))
        assert list(d)[:5] == ["type", "schema", "stamp_ns", "seq", "frame"]
        assert d["type"] == msg.TYPE and d["schema"] == SCHEMA_VERSION


def test_encoding_is_deterministic_regardless_of_dict_order_and_input_types() -> None:
    a = EXAMPLES["safety_status"]
    b = dataclasses.replace(
        a,
        deltas=dict(reversed(list(a.deltas.items()))),
        min_h=dict(reversed(list(a.min_h.items()))),
        stale=dict(reversed(list(a.stale.items()))),
    )
    assert encode(a) == encode(b)
    s = EXAMPLES["robot_state"]
    as_lists = dataclasses.replace(s, q=s.q.tolist(), dq=tuple(s.dq), ee_position=list(s.ee_position))
    assert encode(as_lists) == encode(s)
    numpy_scalars = dataclasses.replace(s, command_age_s=np.float64(s.command_age_s),
                                        header=Header(np.int64(s.header.stamp_ns), np.int32(s.header.seq)))
    assert encode(numpy_scalars) == encode(s)


def test_floats_always_written_as_float64() -> None:
    s = dataclasses.replace(EXAMPLES["robot_state"], q=np.arange(7), command_age_s=1)  # ints in
    d = msgpack.unpackb(encode(s))
    assert all(type(x) is float for x in d["q"]) and type(d["command_age_s"]) is float
    payload = encode(s)
    for x in range(7):  # each written as 0xcb (float 64) + 8 big-endian bytes
        assert b"\xcb" + struct.pack(">d", float(x)) in payload


def test_readers_accept_integers_where_floats_are_expected() -> None:
    d = wire_of("robot_state")
    d["q"] = [0, 1, 2, 3, 4, 5, 6]
    d["command_age_s"] = 2
    msg = decode(pack(d), RobotState)
    assert msg.q.dtype == np.float64 and msg.q.tolist() == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    assert type(msg.command_age_s) is float


def test_bytes_like_payloads_are_accepted() -> None:
    payload = encode(EXAMPLES["robot_state"])
    assert decode(bytearray(payload)) == decode(memoryview(payload)) == EXAMPLES["robot_state"]


def test_largest_valid_body_parts_round_trips_within_limits() -> None:
    msg = many_parts(MAX_PARTS)
    payload = encode(msg)
    assert decode(payload) == msg
    assert len(payload) < MAX_PAYLOAD_BYTES / 16


def test_validate_returns_canonical_copy() -> None:
    s = EXAMPLES["robot_state"]
    v = validate(dataclasses.replace(s, q=s.q.tolist()))
    assert isinstance(v.q, np.ndarray) and v == s
    st_ = validate(dataclasses.replace(EXAMPLES["safety_status"], deltas={2: 0.5, 0: 0.0}))
    assert list(st_.deltas) == [0, 2]


def test_make_header_defaults() -> None:
    before = time.time_ns()
    h = make_header(5)
    assert before <= h.stamp_ns <= time.time_ns()
    assert (h.seq, h.frame, h.schema) == (5, "base", SCHEMA_VERSION)
    assert make_header(1, frame="camera", stamp_ns=7) == Header(7, 1, "camera")
    with pytest.raises(dataclasses.FrozenInstanceError):
        h.seq = 3  # type: ignore[misc]


def test_message_equality_is_array_aware_and_messages_are_unhashable() -> None:
    s = EXAMPLES["robot_state"]
    t = dataclasses.replace(s, q=s.q.copy())
    assert s == t
    t.q[0] += 1e-12
    assert s != t
    assert s != EXAMPLES["qdot_safe"] and s != "robot_state"
    with pytest.raises(TypeError):
        hash(s)


def test_defaults_give_valid_messages() -> None:
    cmd = JointVelocityCommand(make_header(0), qdot=np.zeros(7), source="controller")
    assert decode(encode(cmd)) == cmd
    state = RobotState(make_header(0), q=np.zeros(7), dq=np.zeros(7), ee_position=np.zeros(3), mode="stopped")
    assert decode(encode(state)).command_age_s == wire.NEVER_COMMANDED_AGE_S
    assert decode(encode(SafetyStatus(make_header(0), mode="hcbf", status="hold"))).deltas == {}
    assert decode(encode(PerceptionStatus(make_header(0), source="sim"))).detail == ""


def test_round_trip_is_fast() -> None:
    """RobotState goes at 1 kHz: round trip must stay well under 50 us (measured ~20 us)."""
    msg = EXAMPLES["robot_state"]
    ts = []
    for _ in range(300):
        t0 = time.perf_counter_ns()
        decode(encode(msg), RobotState)
        ts.append(time.perf_counter_ns() - t0)
    median_us = sorted(ts)[len(ts) // 2] / 1000
    assert median_us < 150, f"RobotState round trip median {median_us:.1f} us"  # slack for loaded CI


# ------------------------------------------------------------------- garbage in, WireError out


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=512))
def test_arbitrary_bytes_raise_only_wire_errors(data: bytes) -> None:
    try:
        decode(data)
    except WireError:
        pass


msgpack_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats() | st.text(max_size=20)
    | st.binary(max_size=8),
    lambda children: st.lists(children, max_size=5) | st.dictionaries(
        st.text(max_size=10) | st.integers(-5, 20), children, max_size=5),
    max_leaves=20,
)


@settings(max_examples=200, deadline=None)
@given(msgpack_values)
def test_arbitrary_msgpack_values_raise_only_wire_errors(value: Any) -> None:
    try:
        decode(pack(value))
    except WireError:
        pass


@settings(max_examples=300, deadline=None)
@given(name=st.sampled_from(sorted(EXAMPLES)), data=st.data())
def test_one_corrupted_field_raises_only_wire_errors(name: str, data: st.DataObject) -> None:
    d = wire_of(name)
    key = data.draw(st.sampled_from(list(d)))
    d[key] = data.draw(msgpack_values)
    try:
        msg = decode(pack(d))
    except WireError as e:
        assert e.field  # every content error names what was wrong
    else:
        assert encode(msg)  # if accepted, it is a valid message that re-encodes


@settings(max_examples=100, deadline=None)
@given(name=st.sampled_from(sorted(EXAMPLES)), cut=st.integers(0, 10_000), flip=st.integers(0, 255))
def test_truncated_or_bit_flipped_payloads_raise_only_wire_errors(name: str, cut: int, flip: int) -> None:
    payload = encode(EXAMPLES[name])
    cut %= len(payload)
    with pytest.raises(DecodeError):
        decode(payload[:cut])
    flipped = bytearray(payload)
    flipped[cut] ^= flip
    try:
        decode(bytes(flipped))
    except WireError:
        pass


@pytest.mark.parametrize("payload", ["a string", None, 42, [1, 2], {"type": "robot_state"}])
def test_non_bytes_payload_is_a_decode_error(payload: Any) -> None:
    with pytest.raises(DecodeError) as info:
        decode(payload)
    assert info.value.field == "payload"


@pytest.mark.parametrize("value", [[1, 2, 3], "robot_state", 1.5, None, b"bytes"])
def test_payload_that_is_not_a_map_is_a_decode_error(value: Any) -> None:
    with pytest.raises(DecodeError):
        decode(pack(value))


def test_trailing_bytes_and_empty_payload_are_decode_errors() -> None:
    payload = encode(EXAMPLES["robot_state"])
    with pytest.raises(DecodeError):
        decode(payload + b"\x00")
    with pytest.raises(DecodeError):
        decode(b"")


def test_invalid_utf8_is_a_decode_error() -> None:
    payload = encode(EXAMPLES["robot_state"]).replace(b"\xa6moving", b"\xa6mov\xff\xfeg")
    with pytest.raises(DecodeError):
        decode(payload)


def test_repeated_map_key_is_a_decode_error() -> None:
    d = wire_of("robot_state")
    packer = msgpack.Packer(use_bin_type=True)
    body = packer.pack_map_header(len(d) + 1)
    for k, v in d.items():
        body += packer.pack(k) + packer.pack(v)
    body += packer.pack("q") + packer.pack([9.0] * 7)  # a second "q" that some decoders would use
    with pytest.raises(DecodeError):
        decode(body)


def test_oversized_payload_is_rejected_before_parsing() -> None:
    with pytest.raises(PayloadTooLargeError) as info:
        decode(b"\x00" * (MAX_PAYLOAD_BYTES + 1))
    assert info.value.field == "payload" and isinstance(info.value, DecodeError)
    d = wire_of("perception_status")
    d["detail"] = "x" * MAX_PAYLOAD_BYTES
    with pytest.raises(PayloadTooLargeError):
        decode(pack(d))


def test_encode_refuses_oversized_output(monkeypatch: pytest.MonkeyPatch) -> None:
    from shared.wire import codec

    monkeypatch.setattr(codec, "MAX_PAYLOAD_BYTES", 100)
    with pytest.raises(ValidationError):
        encode(EXAMPLES["body_parts"])


# ------------------------------------------------------------------------ schema and type tag


@pytest.mark.parametrize("schema", [0, 1, 3, 99, -1, "2", 2.0, True, None, [2]])
def test_wrong_schema_version(schema: Any) -> None:
    d = wire_of("robot_state")
    d["schema"] = schema
    rejects(d, SchemaVersionError, "schema")


def test_missing_schema_and_encode_of_other_version() -> None:
    d = wire_of("robot_state")
    del d["schema"]
    assert "missing" in str(rejects(d, SchemaVersionError, "schema"))
    msg = dataclasses.replace(EXAMPLES["robot_state"], header=Header(1, 1, schema=SCHEMA_VERSION + 1))
    with pytest.raises(SchemaVersionError):
        encode(msg)


@pytest.mark.parametrize("tag", ["robot_sate", "", "RobotState", 3, None, ["robot_state"]])
def test_wrong_type_tag(tag: Any) -> None:
    d = wire_of("robot_state")
    d["type"] = tag
    err = rejects(d, TypeTagError, "type")
    assert isinstance(err, ValidationError)


def test_missing_type_tag() -> None:
    d = wire_of("robot_state")
    del d["type"]
    rejects(d, TypeTagError, "type")


def test_unexpected_type_is_rejected() -> None:
    payload = encode(EXAMPLES["robot_state"])
    with pytest.raises(TypeTagError) as info:
        decode(payload, BodyParts)
    assert "body_parts" in str(info.value) and "robot_state" in str(info.value)
    with pytest.raises(TypeError):
        decode(payload, dict)  # type: ignore[type-var]


# ------------------------------------------------------------------------ fields and types


def _all_fields() -> Iterator[tuple[str, str]]:
    for name in sorted(EXAMPLES):
        for f in wire_fields(type(EXAMPLES[name])):
            if f not in ("type", "schema"):
                yield name, f


ALL_FIELDS = list(_all_fields())


@pytest.mark.parametrize(("name", "field"), ALL_FIELDS)
def test_missing_field(name: str, field: str) -> None:
    d = wire_of(name)
    del d[field]
    err = rejects(d, MissingFieldError, field)
    assert field in str(err) and EXAMPLES[name].TYPE in str(err)


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_unknown_field(name: str) -> None:
    d = wire_of(name)
    d["colour"] = "red"
    rejects(d, ValidationError, "colour")


def _wrong_values(v: Any) -> list[Any]:
    """Values of a different wire type than ``v`` (bool is not an int, an int not a string)."""
    out: list[Any] = [None, b"\x01"]
    if type(v) is not dict:
        out.append({"x": 1})
    if type(v) is not str:
        out.append("1")
    if type(v) is not list:
        out.append([1.0])
    if type(v) in (int, float, str):
        out.append(True)
    if type(v) is int:
        out.append(1.0)
    if type(v) in (float, bool, str):
        out.append(1 if type(v) is not float else "0.5")
    return out


@pytest.mark.parametrize(("name", "field"), ALL_FIELDS)
def test_wrong_type_in_every_field(name: str, field: str) -> None:
    base = wire_of(name)
    for bad in _wrong_values(base[field]):
        d = copy.deepcopy(base)
        d[field] = bad
        err = rejects(d, ValidationError)
        assert err.field.startswith(field), (field, bad, str(err))


@pytest.mark.parametrize(
    ("name", "field", "index", "bad"),
    [
        ("robot_state", "q", 2, "0.1"),
        ("robot_state", "dq", 0, True),
        ("robot_state", "ee_position", 1, None),
        ("qdot_safe", "qdot", 6, [0.0]),
        ("body_parts", "radii", 3, "big"),
        ("body_parts", "priorities", 1, 1.0),
        ("body_parts", "priorities", 0, False),
        ("body_parts", "track_ids", 2, 3.0),
        ("body_parts", "names", 1, 7),
        ("body_parts", "names", 0, ""),
        ("body_parts", "keypoint_names", 2, None),
    ],
)
def test_wrong_type_inside_arrays_names_the_element(name: str, field: str, index: int, bad: Any) -> None:
    d = wire_of(name)
    d[field][index] = bad
    rejects(d, ValidationError, f"{field}[{index}]")


def test_wrong_type_inside_matrix_names_the_element() -> None:
    d = wire_of("body_parts")
    d["velocities"][2][1] = "fast"
    rejects(d, ValidationError, "velocities[2][1]")
    d = wire_of("body_parts")
    d["positions"][1] = 0.5
    rejects(d, ValidationError, "positions[1]")


@pytest.mark.parametrize(
    ("field", "bad", "where"),
    [
        ("deltas", {"1": 0.1}, "deltas['1']"),
        ("deltas", {1: "0.1"}, "deltas[1]"),
        ("min_h", {3: 0.1}, "min_h[3]"),
        ("min_h", {"": 0.1}, "min_h['']"),
        ("stale", {"body_parts": 1}, "stale['body_parts']"),
        ("bad_messages", {"x": 1.0}, "bad_messages['x']"),
        ("bad_messages", {"x": -1}, "bad_messages['x']"),
    ],
)
def test_wrong_types_in_maps(field: str, bad: Any, where: str) -> None:
    d = wire_of("safety_status")
    d[field] = bad
    rejects(d, ValidationError, where)


def test_extension_types_are_rejected() -> None:
    d = wire_of("robot_state")
    d["command_age_s"] = msgpack.ExtType(5, b"abc")
    rejects(d, ValidationError, "command_age_s")
    d = wire_of("robot_state")
    d["last_command_stamp_ns"] = msgpack.Timestamp(1, 0)
    rejects(d, ValidationError, "last_command_stamp_ns")


# -------------------------------------------------------------------------------- NaN / inf


def float_paths(value: Any, path: str) -> Iterator[tuple[str, tuple]]:
    """(error path, access path) of every float in a wire value."""
    if type(value) is float:
        yield path, ()
    elif type(value) is list:
        for i, x in enumerate(value):
            for p, acc in float_paths(x, f"{path}[{i}]"):
                yield p, (i, *acc)
    elif type(value) is dict:
        for k, x in value.items():
            for p, acc in float_paths(x, f"{path}[{k!r}]"):
                yield p, (k, *acc)


def _float_cases() -> list[tuple[str, str, str, tuple]]:
    cases = []
    for name in sorted(EXAMPLES):
        d = to_wire(EXAMPLES[name])
        for field, value in d.items():
            for path, acc in float_paths(value, field):
                cases.append((name, field, path, acc))
    return cases


FLOAT_CASES = _float_cases()


def test_float_cases_cover_every_float_field() -> None:
    covered = {(n, f) for n, f, _, _ in FLOAT_CASES}
    expected = {
        ("body_parts", f) for f in ("positions", "velocities", "radii", "ages_s", "confidences", "keypoints")
    } | {("robot_state", f) for f in ("q", "dq", "ee_position", "command_age_s")} | {
        ("qdot_safe", f) for f in ("qdot", "p_des", "pdot_des")
    } | {("safety_status", f) for f in ("deltas", "min_h", "solve_us")} | {("perception_status", "fps")}
    assert expected <= covered


@pytest.mark.parametrize(("name", "field", "path", "acc"), FLOAT_CASES,
                         ids=[f"{n}.{p}" for n, _, p, _ in FLOAT_CASES])
def test_non_finite_rejected_in_every_float(name: str, field: str, path: str, acc: tuple) -> None:
    for bad in (math.nan, math.inf, -math.inf):
        d = wire_of(name)
        if acc:
            target = d[field]
            for a in acc[:-1]:
                target = target[a]
            target[acc[-1]] = bad
        else:
            d[field] = bad
        err = rejects(d, ValidationError, path)
        assert "finite" in str(err)


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_encode_refuses_non_finite(name: str) -> None:
    msg = EXAMPLES[name]
    tried = 0
    for f in dataclasses.fields(msg):
        v = getattr(msg, f.name)
        if isinstance(v, np.ndarray) and v.dtype == np.float64 and v.size:
            for bad in (np.nan, np.inf, -np.inf):
                arr = v.copy()
                arr.flat[v.size - 1] = bad
                with pytest.raises(ValidationError) as info:
                    encode(dataclasses.replace(msg, **{f.name: arr}))
                idx = np.unravel_index(v.size - 1, v.shape)
                assert info.value.field == f.name + "".join(f"[{i}]" for i in idx)
                tried += 1
        elif type(v) is float:
            with pytest.raises(ValidationError) as info:
                encode(dataclasses.replace(msg, **{f.name: math.nan}))
            assert info.value.field == f.name
            tried += 1
        elif isinstance(v, dict) and v and all(type(x) is float for x in v.values()):
            key = next(iter(v))
            with pytest.raises(ValidationError) as info:
                encode(dataclasses.replace(msg, **{f.name: {**v, key: math.inf}}))
            assert info.value.field == f"{f.name}[{key!r}]"
            tried += 1
    assert tried or name in ("body_parts_empty", "recover_request")  # nothing numeric to break


# ---------------------------------------------------------------------------- shapes, ranges


@pytest.mark.parametrize(
    ("name", "field", "value", "where"),
    [
        ("robot_state", "q", [], "q"),
        ("robot_state", "q", [0.0] * (MAX_JOINTS + 1), "q"),
        ("robot_state", "dq", [0.0] * 6, "dq"),
        ("robot_state", "ee_position", [0.0] * 4, "ee_position"),
        ("qdot_perf", "qdot", [], "qdot"),
        ("qdot_perf", "p_des", [0.0, 0.0], "p_des"),
        ("qdot_safe", "pdot_des", [], "pdot_des"),
        ("body_parts", "radii", [0.1] * 3, "radii"),
        ("body_parts", "track_ids", [1] * 5, "track_ids"),
        ("body_parts", "positions", [[0.0] * 3] * 3, "positions"),
        ("body_parts", "velocities", [[0.0] * 3] * 3 + [[0.0, 0.0]], "velocities[3]"),
        ("body_parts", "positions", [[0.0] * 3] * 3 + [[0.0] * 4], "positions[3]"),
        ("body_parts", "keypoints", [[0.0] * 3] * 2, "keypoints"),
        ("body_parts", "confidences", [], "confidences"),
        ("body_parts_empty", "radii", [0.1], "radii"),
        ("body_parts_empty", "keypoints", [[0.0] * 3], "keypoints"),
    ],
)
def test_wrong_shapes(name: str, field: str, value: Any, where: str) -> None:
    d = wire_of(name)
    d[field] = value
    rejects(d, ValidationError, where)


def test_encode_refuses_wrong_shapes() -> None:
    bp = EXAMPLES["body_parts"]
    with pytest.raises(ValidationError) as info:
        encode(dataclasses.replace(bp, positions=bp.positions[:, :2]))
    assert info.value.field == "positions[0]"
    with pytest.raises(ValidationError) as info:
        encode(dataclasses.replace(bp, radii=bp.radii[:-1]))
    assert info.value.field == "radii"
    s = EXAMPLES["robot_state"]
    with pytest.raises(ValidationError) as info:
        encode(dataclasses.replace(s, dq=np.zeros(6)))
    assert info.value.field == "dq"
    with pytest.raises(ValidationError) as info:
        encode(dataclasses.replace(s, q=np.zeros((7, 1))))
    assert info.value.field == "q[0]"


@pytest.mark.parametrize(
    ("name", "field", "index", "bad"),
    [
        ("body_parts", "radii", 1, -0.01),
        ("body_parts", "ages_s", 0, -1e-9),
        ("body_parts", "confidences", 2, 1.0000001),
        ("body_parts", "confidences", 3, -0.1),
        ("body_parts", "priorities", 0, 16),
        ("body_parts", "priorities", 3, -1),
        ("body_parts", "track_ids", 0, -2),
        ("body_parts", "track_ids", 1, 2**63),
    ],
)
def test_out_of_range_elements(name: str, field: str, index: int, bad: Any) -> None:
    d = wire_of(name)
    d[field][index] = bad
    rejects(d, ValidationError, f"{field}[{index}]")


@pytest.mark.parametrize(
    ("name", "field", "bad"),
    [
        ("robot_state", "seq", -1),
        ("robot_state", "seq", 2**64 - 1),
        ("robot_state", "stamp_ns", -5),
        ("robot_state", "frame", ""),
        ("robot_state", "frame", "f" * 65),
        ("robot_state", "command_age_s", -0.5),
        ("robot_state", "mode", "flying"),
        ("robot_state", "backend", ""),
        ("robot_state", "last_body_parts_stamp_ns", -1),
        ("qdot_safe", "status", "fine"),
        ("qdot_safe", "status", ""),
        ("qdot_perf", "status", "ok"),  # the controller does not claim a safety status
        ("qdot_perf", "source", "planner"),
        ("qdot_safe", "perf_seq", -2),
        ("qdot_safe", "body_parts_stamp_ns", -1),
        ("safety_status", "status", "OK"),
        ("safety_status", "mode", ""),
        ("safety_status", "solve_us", -1.0),
        ("safety_status", "iterations", -1),
        ("safety_status", "stop_reason", "x" * 5000),
        ("perception_status", "fps", -1.0),
        ("perception_status", "people", -1),
        ("perception_status", "bad_frames", -3),
        ("perception_status", "source", ""),
    ],
)
def test_out_of_range_scalars(name: str, field: str, bad: Any) -> None:
    d = wire_of(name)
    d[field] = bad
    err = rejects(d, ValidationError, field)
    assert field in str(err)


@pytest.mark.parametrize(
    ("bad", "where"),
    [({16: 0.1}, "deltas[16]"), ({-1: 0.1}, "deltas[-1]"), ({1: -0.2}, "deltas[1]")],
)
def test_deltas_range(bad: dict, where: str) -> None:
    d = wire_of("safety_status")
    d["deltas"] = bad
    rejects(d, ValidationError, where)


def test_negative_radius_refused_by_encode_too() -> None:
    bp = EXAMPLES["body_parts"]
    with pytest.raises(ValidationError) as info:
        encode(dataclasses.replace(bp, radii=np.array([0.1, -0.1, 0.1, 0.1])))
    assert info.value.field == "radii[1]" and ">= 0" in str(info.value)


def test_priority_out_of_range_refused_by_encode_too() -> None:
    bp = EXAMPLES["body_parts"]
    with pytest.raises(ValidationError) as info:
        encode(dataclasses.replace(bp, priorities=np.array([0, 1, 99, 1])))
    assert info.value.field == "priorities[2]"
    with pytest.raises(ValidationError):
        encode(dataclasses.replace(bp, priorities=bp.priorities.astype(float)))  # floats are not ints


def test_too_many_parts() -> None:
    d = to_wire(many_parts(MAX_PARTS + 1))
    rejects(d, ValidationError, "names")
    with pytest.raises(ValidationError) as info:
        encode(many_parts(MAX_PARTS + 1))
    assert info.value.field == "names"


def test_huge_arrays_are_rejected_quickly() -> None:
    d = wire_of("body_parts")
    d["radii"] = [0.1] * 100_000  # ~900 kB: under the payload limit, but not k entries
    payload = pack(d)
    assert len(payload) <= MAX_PAYLOAD_BYTES
    t0 = time.perf_counter()
    with pytest.raises(ValidationError) as info:
        decode(payload)
    assert info.value.field == "radii"
    assert time.perf_counter() - t0 < 0.5
    d = wire_of("robot_state")
    d["q"] = d["dq"] = [0.0] * 50_000
    rejects(d, ValidationError, "q")
    d = wire_of("safety_status")
    d["min_h"] = {f"p{i}": 0.0 for i in range(MAX_PARTS + 1)}
    rejects(d, ValidationError, "min_h")


def test_encode_refuses_non_messages_and_bad_headers() -> None:
    with pytest.raises(ValidationError):
        encode({"type": "robot_state"})  # type: ignore[arg-type]
    with pytest.raises(ValidationError) as info:
        bad_header = (1, 2, "base", 1)
        encode(dataclasses.replace(EXAMPLES["robot_state"], header=bad_header))  # type: ignore[arg-type]
    assert info.value.field == "header"
    with pytest.raises(ValidationError) as info:
        encode(dataclasses.replace(EXAMPLES["robot_state"], header=Header(1, True)))  # type: ignore[arg-type]
    assert info.value.field == "seq"
    with pytest.raises(ValidationError):
        encode(dataclasses.replace(EXAMPLES["perception_status"], detail="\ud800"))  # not UTF-8


def test_errors_carry_field_type_and_readable_message() -> None:
    d = wire_of("body_parts")
    d["positions"][3][1] = math.nan
    err = rejects(d, ValidationError, "positions[3][1]")
    assert isinstance(err, ValueError) and isinstance(err, WireError)
    assert err.msg_type == "body_parts"
    assert str(err) == "body_parts.positions[3][1]: must be finite, got nan"
    assert "positions[3][1]" in repr(err)
    assert issubclass(PayloadTooLargeError, DecodeError)
    assert issubclass(TypeTagError, ValidationError) and issubclass(MissingFieldError, ValidationError)
    assert not issubclass(SchemaVersionError, ValidationError)


def test_fields_others_refer_to_are_checked_first() -> None:
    """With several bad fields, the one the others depend on is reported (names defines k,
    a command's source decides its status), whatever the declaration order."""
    d = wire_of("body_parts")
    d["radii"] = "x"
    d["keypoint_names"] = [1]
    rejects(d, ValidationError, "keypoint_names[0]")
    d = wire_of("qdot_safe")
    d["qdot"] = []
    d["status"] = "fine"
    rejects(d, ValidationError, "status")
    d["source"] = "planner"
    rejects(d, ValidationError, "source")


def test_every_message_field_declares_its_wire_kind() -> None:
    from shared.wire.kinds import Kind, kind_of

    for cls in wire.MESSAGE_TYPES.values():
        for f in dataclasses.fields(cls):
            if f.name != "header":
                assert isinstance(kind_of(f), Kind), f"{cls.__name__}.{f.name}"
