"""Encode and decode messages: msgpack maps, validated on both sides.

Encoding rules (schema version 2; docs/wire.md is the reader's version of this):

* A payload is one msgpack **map** with string keys, in a fixed order: ``type`` (type tag,
  e.g. ``"robot_state"``), ``schema`` (int), ``stamp_ns``, ``seq``, ``frame`` (the header,
  flattened), then the message's fields in the order of its dataclass. Every field is always
  written and required when read; unknown fields are rejected (the schema is closed: adding a
  field is a new version).
* Vectors are msgpack arrays of float64 (never float32), matrices arrays of rows, integer
  vectors arrays of ints: any msgpack library in any language reads them without extensions.
  ``deltas`` is a map with integer keys. Readers accept integers where floats are expected
  (some encoders write ``1.0`` as ``1``); writers always write floats.
* Output is deterministic: same message -> same bytes (fixed field order, dict fields sorted
  by key, ints in their smallest msgpack form), so golden vectors in tests/vectors/ are stable
  and any format change shows up as a failing test.
* No non-finite number ever travels: NaN and +-inf are rejected in every float field.

Each field's rule (type, shape, range, choices) is declared once, beside the field in its
message dataclass (a :mod:`shared.wire.kinds` kind); this module derives, at import time, one
plan per message type: the field order and the check order, and each field's *check* (raw
msgpack value -> canonical value, for ``decode``) and *write* (message value -> canonical wire
value, for ``encode``). Both directions run the same checks, so anything ``encode`` writes,
``decode`` accepts, and a decoded message re-encodes to the same bytes. ``encode`` converts
each field once and packs that. ``decode`` never raises anything but
:class:`~shared.wire.errors.WireError` (checked with property tests on arbitrary bytes).

Speed (``python -m shared.wire.bench``), median per call on the 2-core development machine
(shared, under load), Python 3.11, msgpack 1.2 (C extension), numpy 2.4, 2026-12-15; the
dominant cost is Python-level type checking, which is the price of rejecting e.g. ``True`` or
``"0.1"`` inside a float array:

==================================  =======  ========  ========  ==========
message                             bytes    encode    decode    round trip
==================================  =======  ========  ========  ==========
RobotState (7 joints, 1 kHz)        349      ~8 us     ~9.5 us   ~17 us
JointVelocityCommand (7 joints)     307      ~7 us     ~8.5 us   ~15 us
PerceptionStatus                    159      ~4 us     ~5 us     ~9 us
SafetyStatus (example)              337      ~23 us    ~21 us    ~44 us
BodyParts, 4 parts + 3 keypoints    651      ~27 us    ~27 us    ~54 us
BodyParts, 34 parts + 34 keypoints  4485     ~76 us    ~75 us    ~150 us
BodyParts, 256 + 256 (the maximum)  32991    ~470 us   ~410 us   ~0.9 ms
==================================  =======  ========  ========  ==========
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, TypeVar

import msgpack

from .errors import (
    DecodeError,
    MissingFieldError,
    PayloadTooLargeError,
    SchemaVersionError,
    TypeTagError,
    ValidationError,
    WireError,
)
from .kinds import Kind, Str, kind_of, plain, show
from .messages import MESSAGE_TYPES, SCHEMA_VERSION, Header, Message

__all__ = [
    "MAX_PAYLOAD_BYTES",
    "SUPPORTED_SCHEMAS",
    "HEADER_FIELDS",
    "encode",
    "decode",
    "validate",
    "to_wire",
    "wire_fields",
]

M = TypeVar("M", bound=Message)

#: Largest payload accepted (and written); bigger ones are rejected before parsing. The
#: largest valid message (BodyParts with 256 parts and 256 keypoints) is about 33 kB.
MAX_PAYLOAD_BYTES: int = 1 << 20

#: Schema versions this decoder reads.
SUPPORTED_SCHEMAS: frozenset[int] = frozenset({SCHEMA_VERSION})

# (name, check or write) of each field, in the order they are checked.
_Steps = tuple[tuple[str, Callable[[Any, str, dict], Any]], ...]


def _kinds(cls: type) -> dict[str, Kind]:
    """Field name -> wire kind of a message class (or of Header), in declaration order."""
    out = {}
    for f in dataclasses.fields(cls):
        kind = kind_of(f)
        if kind is not None:
            out[f.name] = kind
        elif f.name not in ("header", "schema"):
            raise TypeError(f"{cls.__name__}.{f.name} has no wire kind (declare it with wire(...))")
    return out


def _check_order(kinds: dict[str, Kind]) -> tuple[str, ...]:
    """The fields other fields refer to first (a wrong ``names`` is reported as such, not as
    every per-part array having the wrong length), then the choices that depend on another
    field (a command's ``status`` on its ``source``), then the rest; declaration order within
    each. The first failing check is the error reported."""
    referred = {r for k in kinds.values() for r in k.refs()}

    def rank(name: str) -> int:
        if name in referred:
            return 0
        return 1 if type(kinds[name]) is Str and kinds[name].refs() else 2

    order = tuple(sorted(kinds, key=rank))
    for i, name in enumerate(order):
        assert set(kinds[name].refs()) <= set(order[:i]), f"{name} refers to a field checked later"
    return order


def _steps(kinds: dict[str, Kind], direction: str) -> _Steps:
    return tuple((name, getattr(kinds[name], direction)) for name in _check_order(kinds))


_HEADER_KINDS = _kinds(Header)
assert _check_order(_HEADER_KINDS) == tuple(_HEADER_KINDS), "a Header is built positionally"
_HEADER_CHECKS = _steps(_HEADER_KINDS, "check")
_HEADER_WRITES = _steps(_HEADER_KINDS, "write")

#: Wire names of the header, first in every map.
HEADER_FIELDS: tuple[str, ...] = ("type", "schema", *_HEADER_KINDS)


class _Plan:
    """How one message type maps to the wire, derived once from its fields' kinds: tag, field
    order, and the check (decode) and write (encode) step of each field."""

    __slots__ = ("cls", "tag", "body", "fields", "field_set", "checks", "writes", "slots")

    def __init__(self, cls: type[Message]) -> None:
        kinds = _kinds(cls)
        self.cls = cls
        self.tag = cls.TYPE
        self.body = tuple(kinds)
        self.fields = HEADER_FIELDS + self.body
        self.field_set = frozenset(self.fields)
        self.checks = _steps(kinds, "check")
        self.writes = _steps(kinds, "write")
        # Copied per message and filled in check order: its values stay in declaration order.
        self.slots = dict.fromkeys(self.body)


_PLANS: dict[str, _Plan] = {cls.TYPE: _Plan(cls) for cls in MESSAGE_TYPES.values()}
_PLANS_BY_CLASS: dict[type, _Plan] = {p.cls: p for p in _PLANS.values()}


def wire_fields(cls: type[Message]) -> tuple[str, ...]:
    """The wire map keys of a message type, in the order they are written."""
    return _PLANS_BY_CLASS[cls].fields


def _validate_map(d: dict, plan: _Plan) -> Message:
    """Validate a raw map whose schema and type tag were already checked."""
    try:
        keys = d.keys()
        if keys != plan.field_set:
            for f in plan.fields:
                if f not in d:
                    raise MissingFieldError(f, "required field is missing")
            extra = sorted(k[:40] if type(k) is str else show(k) for k in keys - plan.field_set)
            raise ValidationError(extra[0], f"unknown field (not in schema version {SCHEMA_VERSION})")
        values = []
        for name, check in _HEADER_CHECKS:
            values.append(check(d[name], name, None))
        header = Header(*values, d["schema"])
        got = plan.slots.copy()
        for name, check in plan.checks:
            got[name] = check(d[name], name, got)
        return plan.cls(header, *got.values())  # positional: measurably cheaper than keywords
    except WireError as e:
        e.msg_type = e.msg_type or plan.tag
        raise


# -------------------------------------------------------------------------------- to wire


def _plan_of(msg: Any) -> _Plan:
    plan = _PLANS_BY_CLASS.get(type(msg))
    if plan is None:
        raise ValidationError("", f"not a wire message: {type(msg).__name__}")
    return plan


def _header_of(msg: Message, plan: _Plan) -> Header:
    h = msg.header  # type: ignore[attr-defined]
    if type(h) is not Header:
        raise ValidationError("header", f"must be a Header, got {type(h).__name__}", plan.tag)
    return h


def to_wire(msg: Message) -> dict[str, Any]:
    """The msgpack map for ``msg`` (plain Python values, wire order), *without* validation.

    Useful for tests and for other-language fixtures; :func:`encode` is what services call.
    """
    plan = _plan_of(msg)
    h = _header_of(msg, plan)
    d: dict[str, Any] = {"type": plan.tag, "schema": plain(h.schema)}
    for f in _HEADER_KINDS:
        d[f] = plain(getattr(h, f))
    for f in plan.body:
        d[f] = plain(getattr(msg, f))
    return d


def _check_schema(d: dict) -> None:
    v = d.get("schema")
    if type(v) is not int:
        problem = "missing" if "schema" not in d else f"must be an integer, got {show(v)}"
        raise SchemaVersionError("schema", problem)
    if v not in SUPPORTED_SCHEMAS:
        known = ", ".join(map(str, sorted(SUPPORTED_SCHEMAS)))
        raise SchemaVersionError("schema", f"unsupported schema version {v} (this code reads {known})")


def validate(msg: M) -> M:
    """Check ``msg`` as :func:`decode` would and return its canonical copy (arrays float64/int64,
    dicts sorted). Raises :class:`ValidationError` (or ``SchemaVersionError``)."""
    plan = _plan_of(msg)
    d = to_wire(msg)
    _check_schema(d)
    return _validate_map(d, plan)  # type: ignore[return-value]


def encode(msg: Message) -> bytes:
    """Validate ``msg`` and return its canonical msgpack bytes.

    Raises :class:`ValidationError` instead of writing a non-finite, mis-shaped, out-of-range or
    oversized message, so a bug in one service cannot put garbage on the bus. One pass: each
    field's kind checks its value and gives its canonical wire form, which is what is packed.
    """
    plan = _plan_of(msg)
    h = _header_of(msg, plan)
    d: dict[str, Any] = {"type": plan.tag, "schema": plain(h.schema)}
    _check_schema(d)
    got = plan.slots.copy()
    try:
        for name, write in _HEADER_WRITES:
            d[name] = write(getattr(h, name), name, d)
        for name, write in plan.writes:
            got[name] = write(getattr(msg, name), name, got)
    except WireError as e:
        e.msg_type = e.msg_type or plan.tag
        raise
    d.update(got)  # declaration order: the wire order
    try:
        data = msgpack.packb(d, use_bin_type=True, use_single_float=False)
    except (ValueError, TypeError, OverflowError) as e:  # e.g. a str with lone surrogates (not UTF-8)
        raise ValidationError("", f"cannot be packed: {type(e).__name__}: {str(e)[:80]}", msg.TYPE) from None
    if len(data) > MAX_PAYLOAD_BYTES:
        raise ValidationError("", f"encoded size {len(data)} B exceeds {MAX_PAYLOAD_BYTES} B", msg.TYPE)
    return data


class _DuplicateKey(Exception):
    pass


def _pairs_to_dict(pairs: list) -> dict:
    # A map with a repeated key is ambiguous (decoders differ in which copy wins): reject it.
    d = dict(pairs)
    if len(d) != len(pairs):
        raise _DuplicateKey()
    return d


def decode(payload: bytes | bytearray | memoryview, expected: type[M] | None = None) -> M:
    """Parse and fully validate one payload; return the message.

    ``expected`` (a message class) additionally requires that type, e.g.
    ``decode(sample.payload.to_bytes(), RobotState)``; use ``Keys.message_type_for(key)``.
    Raises only :class:`WireError` subclasses for bad payloads: ``DecodeError`` (not bytes,
    too large, not msgpack, not a map), ``SchemaVersionError``, ``ValidationError``
    (including ``TypeTagError`` and ``MissingFieldError``). A programming error in the call
    itself (``expected`` not a message class) raises ``TypeError``.
    """
    if expected is not None and expected not in _PLANS_BY_CLASS:
        raise TypeError(f"expected must be a message class, got {expected!r}")
    if isinstance(payload, (bytes, bytearray)):
        size = len(payload)
    elif isinstance(payload, memoryview):
        size = payload.nbytes
    else:
        raise DecodeError("payload", f"must be bytes, got {type(payload).__name__}")
    if size > MAX_PAYLOAD_BYTES:
        raise PayloadTooLargeError("payload", f"{size} B exceeds the {MAX_PAYLOAD_BYTES} B limit")
    try:
        d = msgpack.unpackb(
            payload,
            raw=False,
            use_list=True,
            strict_map_key=False,
            object_pairs_hook=_pairs_to_dict,
        )
    except _DuplicateKey:
        raise DecodeError("payload", "map with a repeated key") from None
    except Exception as e:  # msgpack raises several types (ExtraData, ValueError, TypeError...)
        raise DecodeError("payload", f"not valid msgpack: {type(e).__name__}: {str(e)[:80]}") from None
    if type(d) is not dict:
        raise DecodeError("payload", f"must be a msgpack map, got {show(d)}")
    _check_schema(d)
    tag = d.get("type")
    plan = _PLANS.get(tag) if type(tag) is str else None
    if plan is None:
        problem = "missing" if "type" not in d else f"unknown message type {show(tag)}"
        raise TypeTagError("type", problem)
    if expected is not None and plan.cls is not expected:
        raise TypeTagError("type", f"expected {expected.TYPE!r}, got {tag!r}")
    return _validate_map(d, plan)  # type: ignore[return-value]
