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

Validation is the same code on both sides: ``encode`` converts the message to its wire map,
validates that map exactly like ``decode`` would, and packs the *validated* values, so
anything ``encode`` writes, ``decode`` accepts. ``decode`` never raises anything but
:class:`~shared.wire.errors.WireError` (checked with property tests on arbitrary bytes).

Speed (``python -m shared.wire.bench``), median per call on the 2-core development machine,
Python 3.11, msgpack 1.2 (C extension), numpy 2.4; the dominant cost is Python-level type
checking, which is the price of rejecting e.g. ``True`` or ``"0.1"`` inside a float array:

==================================  =======  ========  ========  ==========
message                             bytes    encode    decode    round trip
==================================  =======  ========  ========  ==========
RobotState (7 joints, 1 kHz)        349      ~11 us    ~8 us     ~19 us
JointVelocityCommand (7 joints)     307      ~11 us    ~8 us     ~18 us
PerceptionStatus                    159      ~6 us     ~4.5 us   ~11 us
SafetyStatus (example)              337      ~22 us    ~15 us    ~37 us
BodyParts, 4 parts + 3 keypoints    651      ~34 us    ~26 us    ~61 us
BodyParts, 34 parts + 34 keypoints  4485     ~113 us   ~81 us    ~194 us
BodyParts, 256 + 256 (the maximum)  32991    ~600 us   ~400 us   ~1.0 ms
==================================  =======  ========  ========  ==========
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from itertools import chain
from typing import Any, TypeVar

import msgpack
import numpy as np

from .errors import (
    DecodeError,
    MissingFieldError,
    PayloadTooLargeError,
    SchemaVersionError,
    TypeTagError,
    ValidationError,
    WireError,
)
from .messages import (
    COMMAND_SOURCES,
    MAX_JOINTS,
    MAX_KEYPOINTS,
    MAX_PARTS,
    MAX_PRIORITY,
    MESSAGE_TYPES,
    ROBOT_MODES,
    SCHEMA_VERSION,
    STATUSES,
    BodyParts,
    Header,
    JointVelocityCommand,
    Message,
    PerceptionStatus,
    RecoverRequest,
    RobotState,
    SafetyStatus,
)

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

#: Wire names of the header, first in every map.
HEADER_FIELDS: tuple[str, ...] = ("type", "schema", "stamp_ns", "seq", "frame")

MAX_NAME_LEN = 64  # body-part / keypoint names, frame, source, mode, backend
MAX_KEY_LEN = 256  # keys of stale / bad_messages (may be key expressions)
MAX_TEXT_LEN = 4096  # free text: detail, stop_reason
MAX_DICT_ENTRIES = 256

_INT64_MAX = (1 << 63) - 1
_NUM = frozenset((float, int))  # bool is not int here: checks use type(), not isinstance()


# --------------------------------------------------------------------------- field checks
# Each check takes the raw decoded value and the field path (for the error), and returns the
# canonical Python value or raises ValidationError. They test type() exactly, so bool never
# passes for int/float, and a str never passes for a number.


def _show(v: Any) -> str:
    """Short description of a bad value for an error message (hostile values can be huge)."""
    if type(v) in (float, int, bool) or v is None:
        return repr(v)
    if type(v) is str:
        return repr(v) if len(v) <= 40 else repr(v[:40]) + "..."
    return type(v).__name__


def _int(v: Any, name: str, lo: int = 0, hi: int = _INT64_MAX) -> int:
    if type(v) is not int:
        raise ValidationError(name, f"must be an integer, got {_show(v)}")
    if v < lo:
        raise ValidationError(name, f"must be >= {lo}, got {v}")
    if v > hi:
        raise ValidationError(name, f"must be <= {hi}, got {v}")
    return v


def _float(v: Any, name: str, lo: float | None = None, hi: float | None = None) -> float:
    t = type(v)
    if t is int:
        v = float(v)
    elif t is not float:
        raise ValidationError(name, f"must be a number, got {_show(v)}")
    elif not math.isfinite(v):
        raise ValidationError(name, f"must be finite, got {v!r}")
    if lo is not None and v < lo:
        raise ValidationError(name, f"must be >= {lo}, got {v!r}")
    if hi is not None and v > hi:
        raise ValidationError(name, f"must be <= {hi}, got {v!r}")
    return v


def _bool(v: Any, name: str) -> bool:
    if type(v) is not bool:
        raise ValidationError(name, f"must be a boolean, got {_show(v)}")
    return v


def _str(
    v: Any,
    name: str,
    *,
    choices: tuple[str, ...] | None = None,
    max_len: int = MAX_NAME_LEN,
    allow_empty: bool = False,
) -> str:
    if type(v) is not str:
        raise ValidationError(name, f"must be a string, got {_show(v)}")
    if choices is not None:
        if v not in choices:
            raise ValidationError(name, f"must be one of {', '.join(map(repr, choices))}; got {_show(v)}")
    elif not v and not allow_empty:
        raise ValidationError(name, "must not be empty")
    elif len(v) > max_len:
        raise ValidationError(name, f"must be at most {max_len} characters, got {len(v)}")
    return v


def _list(v: Any, name: str, n: int | None, why: str, lo: int = 0, hi: int = _INT64_MAX) -> list:
    """An array of exactly ``n`` items (``why`` says where n comes from) or of lo..hi items."""
    if type(v) is not list:
        raise ValidationError(name, f"must be an array, got {_show(v)}")
    if n is not None:
        if len(v) != n:
            raise ValidationError(name, f"must have {n} entries ({why}), got {len(v)}")
    elif not lo <= len(v) <= hi:
        raise ValidationError(name, f"must have {lo}..{hi} entries ({why}), got {len(v)}")
    return v


def _first_non_number(items: list, name: str) -> ValidationError:
    for i, x in enumerate(items):
        if type(x) not in _NUM:
            return ValidationError(f"{name}[{i}]", f"must be a number, got {_show(x)}")
    raise AssertionError("unreachable")  # pragma: no cover


def _check_values(arr: np.ndarray, name: str, lo: float | None, hi: float | None) -> None:
    """Finite and in range, reporting the first offending element by its index path."""
    if not np.isfinite(arr).all():
        _raise_at(arr, ~np.isfinite(arr), name, "must be finite")
    if lo is not None and (arr < lo).any():
        _raise_at(arr, arr < lo, name, f"must be >= {lo}")
    if hi is not None and (arr > hi).any():
        _raise_at(arr, arr > hi, name, f"must be <= {hi}")


def _raise_at(arr: np.ndarray, bad: np.ndarray, name: str, what: str) -> None:
    idx = tuple(int(i) for i in np.argwhere(bad)[0])
    path = name + "".join(f"[{i}]" for i in idx)
    raise ValidationError(path, f"{what}, got {float(arr[idx])!r}")


def _f64_vec(
    v: Any,
    name: str,
    n: int | None = None,
    why: str = "",
    *,
    lo_len: int = 0,
    hi_len: int = MAX_JOINTS,
    lo: float | None = None,
    hi: float | None = None,
) -> np.ndarray:
    items = _list(v, name, n, why, lo_len, hi_len)
    if not set(map(type, items)) <= _NUM:
        raise _first_non_number(items, name)
    # Plain-Python fast path (these lists are short): a sum is finite iff every term is
    # finite, barring overflow, and min/max are exact; numpy only locates the culprit.
    if not math.isfinite(sum(items, 0.0)) or (
        items and ((lo is not None and min(items) < lo) or (hi is not None and max(items) > hi))
    ):
        _check_values(np.array(items, dtype=np.float64), name, lo, hi)
    return np.array(items, dtype=np.float64)


def _f64_rows(v: Any, name: str, rows: int, why: str, cols: int = 3) -> np.ndarray:
    items = _list(v, name, rows, why)
    # Whole-array checks in C first (map/set); walk row by row only to name the culprit.
    if items and (set(map(type, items)) != {list} or set(map(len, items)) != {cols}):
        for i, row in enumerate(items):
            if type(row) is not list or len(row) != cols:
                got = f"{len(row)} entries" if type(row) is list else _show(row)
                raise ValidationError(f"{name}[{i}]", f"must be an array of {cols} numbers, got {got}")
    if not set(map(type, chain.from_iterable(items))) <= _NUM:
        for i, row in enumerate(items):
            if not set(map(type, row)) <= _NUM:
                raise _first_non_number(row, f"{name}[{i}]")
    arr = np.fromiter(chain.from_iterable(items), dtype=np.float64, count=rows * cols).reshape(rows, cols)
    _check_values(arr, name, None, None)
    return arr


def _i64_vec(v: Any, name: str, n: int, why: str, lo: int, hi: int) -> np.ndarray:
    items = _list(v, name, n, why)
    if not set(map(type, items)) <= {int}:
        for i, x in enumerate(items):
            if type(x) is not int:
                raise ValidationError(f"{name}[{i}]", f"must be an integer, got {_show(x)}")
    if items and (min(items) < lo or max(items) > hi):
        for i, x in enumerate(items):
            _int(x, f"{name}[{i}]", lo, hi)
    return np.array(items, dtype=np.int64)


def _str_list(v: Any, name: str, max_items: int, why: str) -> list[str]:
    items = _list(v, name, None, why, 0, max_items)
    if items and (
        set(map(type, items)) != {str} or min(map(len, items)) == 0 or max(map(len, items)) > MAX_NAME_LEN
    ):
        for i, s in enumerate(items):
            _str(s, f"{name}[{i}]")
    return list(items)


def _dict(
    v: Any,
    name: str,
    key: Callable[[Any, str], Any],
    value: Callable[[Any, str], Any],
    max_entries: int = MAX_DICT_ENTRIES,
) -> dict:
    if type(v) is not dict:
        raise ValidationError(name, f"must be a map, got {_show(v)}")
    if len(v) > max_entries:
        raise ValidationError(name, f"must have at most {max_entries} entries, got {len(v)}")
    out = {}
    for k, x in v.items():
        path = f"{name}[{_show(k)}]"
        out[key(k, path)] = value(x, path)
    return dict(sorted(out.items()))  # canonical order; keys are all one type here


def _level(k: Any, path: str) -> int:
    return _int(k, path, 0, MAX_PRIORITY)


def _name_key(k: Any, path: str) -> str:
    return _str(k, path, max_len=MAX_NAME_LEN)


def _long_key(k: Any, path: str) -> str:
    return _str(k, path, max_len=MAX_KEY_LEN)


def _non_negative(x: Any, path: str) -> float:
    return _float(x, path, lo=0.0)


def _count(x: Any, path: str) -> int:
    return _int(x, path, 0)


# ------------------------------------------------------------------------ message checks
# One function per type: raw map (keys already checked) + validated header -> message.


def _v_body_parts(d: dict, h: Header) -> BodyParts:
    names = _str_list(d["names"], "names", MAX_PARTS, f"at most {MAX_PARTS} parts")
    k = len(names)
    why = "one per part, k = len(names)"
    kp_names = _str_list(d["keypoint_names"], "keypoint_names", MAX_KEYPOINTS, f"at most {MAX_KEYPOINTS}")
    return BodyParts(
        header=h,
        names=names,
        track_ids=_i64_vec(d["track_ids"], "track_ids", k, why, -1, _INT64_MAX),
        positions=_f64_rows(d["positions"], "positions", k, why),
        velocities=_f64_rows(d["velocities"], "velocities", k, why),
        radii=_f64_vec(d["radii"], "radii", k, why, lo=0.0),
        priorities=_i64_vec(d["priorities"], "priorities", k, why, 0, MAX_PRIORITY),
        ages_s=_f64_vec(d["ages_s"], "ages_s", k, why, lo=0.0),
        confidences=_f64_vec(d["confidences"], "confidences", k, why, lo=0.0, hi=1.0),
        keypoints=_f64_rows(d["keypoints"], "keypoints", len(kp_names), "one per keypoint name"),
        keypoint_names=kp_names,
    )


def _v_command(d: dict, h: Header) -> JointVelocityCommand:
    source = _str(d["source"], "source", choices=COMMAND_SOURCES)
    status = _str(d["status"], "status", choices=("",) if source == "controller" else STATUSES)
    return JointVelocityCommand(
        header=h,
        qdot=_f64_vec(d["qdot"], "qdot", lo_len=1, hi_len=MAX_JOINTS, why="joints"),
        source=source,
        status=status,
        body_parts_stamp_ns=_int(d["body_parts_stamp_ns"], "body_parts_stamp_ns"),
        state_stamp_ns=_int(d["state_stamp_ns"], "state_stamp_ns"),
        perf_seq=_int(d["perf_seq"], "perf_seq", -1),
        p_des=_f64_vec(d["p_des"], "p_des", 3, "x, y, z"),
        pdot_des=_f64_vec(d["pdot_des"], "pdot_des", 3, "x, y, z"),
    )


def _v_robot_state(d: dict, h: Header) -> RobotState:
    q = _f64_vec(d["q"], "q", lo_len=1, hi_len=MAX_JOINTS, why="joints")
    return RobotState(
        header=h,
        q=q,
        dq=_f64_vec(d["dq"], "dq", len(q), "n = len(q)"),
        ee_position=_f64_vec(d["ee_position"], "ee_position", 3, "x, y, z"),
        mode=_str(d["mode"], "mode", choices=ROBOT_MODES),
        command_age_s=_float(d["command_age_s"], "command_age_s", lo=0.0),
        backend=_str(d["backend"], "backend"),
        last_command_stamp_ns=_int(d["last_command_stamp_ns"], "last_command_stamp_ns"),
        last_body_parts_stamp_ns=_int(d["last_body_parts_stamp_ns"], "last_body_parts_stamp_ns"),
        stale=_bool(d["stale"], "stale"),
        fault=_str(d["fault"], "fault", max_len=MAX_TEXT_LEN, allow_empty=True),
        clock_offset_s=_float(d["clock_offset_s"], "clock_offset_s"),
    )


def _v_safety_status(d: dict, h: Header) -> SafetyStatus:
    return SafetyStatus(
        header=h,
        mode=_str(d["mode"], "mode"),
        status=_str(d["status"], "status", choices=STATUSES),
        deltas=_dict(d["deltas"], "deltas", _level, _non_negative, MAX_PRIORITY + 1),
        min_h=_dict(d["min_h"], "min_h", _name_key, _float, MAX_PARTS),
        solve_us=_float(d["solve_us"], "solve_us", lo=0.0),
        iterations=_int(d["iterations"], "iterations"),
        stale=_dict(d["stale"], "stale", _long_key, _bool),
        bad_messages=_dict(d["bad_messages"], "bad_messages", _long_key, _count),
        stop_reason=_str(d["stop_reason"], "stop_reason", max_len=MAX_TEXT_LEN, allow_empty=True),
        stage=_str(d["stage"], "stage", allow_empty=True),
        margins=_dict(d["margins"], "margins", _name_key, _non_negative, MAX_PARTS),
        environment_min_h=_dict(d["environment_min_h"], "environment_min_h", _name_key, _float),
    )


def _v_perception_status(d: dict, h: Header) -> PerceptionStatus:
    return PerceptionStatus(
        header=h,
        source=_str(d["source"], "source"),
        fps=_float(d["fps"], "fps", lo=0.0),
        stale=_bool(d["stale"], "stale"),
        people=_int(d["people"], "people"),
        bad_frames=_int(d["bad_frames"], "bad_frames"),
        detail=_str(d["detail"], "detail", max_len=MAX_TEXT_LEN, allow_empty=True),
    )


def _v_recover_request(d: dict, h: Header) -> RecoverRequest:
    return RecoverRequest(header=h, reason=_str(d["reason"], "reason", max_len=MAX_TEXT_LEN, allow_empty=True))


class _Spec:
    """How one message type maps to the wire: tag, field order, checker."""

    __slots__ = ("cls", "tag", "body", "fields", "field_set", "check")

    def __init__(self, cls: type[Message], check: Callable[[dict, Header], Message]) -> None:
        self.cls = cls
        self.tag = cls.TYPE
        fields = dataclasses.fields(cls)  # type: ignore[arg-type]
        self.body = tuple(f.name for f in fields if f.name != "header")
        self.fields = HEADER_FIELDS + self.body
        self.field_set = frozenset(self.fields)
        self.check = check


_SPECS: dict[str, _Spec] = {
    s.tag: s
    for s in (
        _Spec(BodyParts, _v_body_parts),
        _Spec(JointVelocityCommand, _v_command),
        _Spec(RobotState, _v_robot_state),
        _Spec(SafetyStatus, _v_safety_status),
        _Spec(PerceptionStatus, _v_perception_status),
        _Spec(RecoverRequest, _v_recover_request),
    )
}
_SPECS_BY_CLASS: dict[type, _Spec] = {s.cls: s for s in _SPECS.values()}
assert set(_SPECS) == set(MESSAGE_TYPES), "every message type needs a codec spec"


def wire_fields(cls: type[Message]) -> tuple[str, ...]:
    """The wire map keys of a message type, in the order they are written."""
    return _SPECS_BY_CLASS[cls].fields


def _validate_map(d: dict, spec: _Spec) -> Message:
    """Validate a raw map whose schema and type tag were already checked."""
    try:
        keys = d.keys()
        if keys != spec.field_set:
            for f in spec.fields:
                if f not in d:
                    raise MissingFieldError(f, "required field is missing")
            extra = sorted(k[:40] if type(k) is str else _show(k) for k in keys - spec.field_set)
            raise ValidationError(extra[0], f"unknown field (not in schema version {SCHEMA_VERSION})")
        header = Header(
            stamp_ns=_int(d["stamp_ns"], "stamp_ns"),
            seq=_int(d["seq"], "seq"),
            frame=_str(d["frame"], "frame"),
            schema=d["schema"],
        )
        return spec.check(d, header)
    except WireError as e:
        e.msg_type = e.msg_type or spec.tag
        raise


# -------------------------------------------------------------------------------- to wire


_SCALARS = frozenset((str, int, float, bool, type(None)))


def _plain(x: Any) -> Any:
    """numpy -> plain Python, recursively, without judging types (the checks do that)."""
    t = type(x)
    if t in _SCALARS:
        return x
    if t is np.ndarray:
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, (list, tuple)):
        return [_plain(e) for e in x]
    if isinstance(x, dict):
        return {(k.item() if isinstance(k, np.generic) else k): _plain(v) for k, v in x.items()}
    if isinstance(x, np.ndarray):
        return x.tolist()
    return x


def _spec_of(msg: Any) -> _Spec:
    spec = _SPECS_BY_CLASS.get(type(msg))
    if spec is None:
        raise ValidationError("", f"not a wire message: {type(msg).__name__}")
    return spec


def to_wire(msg: Message) -> dict[str, Any]:
    """The msgpack map for ``msg`` (plain Python values, wire order), *without* validation.

    Useful for tests and for other-language fixtures; :func:`encode` is what services call.
    """
    spec = _spec_of(msg)
    h = msg.header  # type: ignore[attr-defined]
    if type(h) is not Header:
        raise ValidationError("header", f"must be a Header, got {type(h).__name__}", spec.tag)
    d: dict[str, Any] = {
        "type": spec.tag,
        "schema": _plain(h.schema),
        "stamp_ns": _plain(h.stamp_ns),
        "seq": _plain(h.seq),
        "frame": _plain(h.frame),
    }
    for f in spec.body:
        d[f] = _plain(getattr(msg, f))
    return d


def _check_schema(d: dict) -> None:
    v = d.get("schema")
    if type(v) is not int:
        problem = "missing" if "schema" not in d else f"must be an integer, got {_show(v)}"
        raise SchemaVersionError("schema", problem)
    if v not in SUPPORTED_SCHEMAS:
        known = ", ".join(map(str, sorted(SUPPORTED_SCHEMAS)))
        raise SchemaVersionError("schema", f"unsupported schema version {v} (this code reads {known})")


def validate(msg: M) -> M:
    """Check ``msg`` as :func:`decode` would and return its canonical copy (arrays float64/int64,
    dicts sorted). Raises :class:`ValidationError` (or ``SchemaVersionError``)."""
    spec = _spec_of(msg)
    d = to_wire(msg)
    _check_schema(d)
    return _validate_map(d, spec)  # type: ignore[return-value]


def encode(msg: Message) -> bytes:
    """Validate ``msg`` and return its canonical msgpack bytes.

    Raises :class:`ValidationError` instead of writing a non-finite, mis-shaped, out-of-range or
    oversized message, so a bug in one service cannot put garbage on the bus.
    """
    canonical = validate(msg)
    try:
        data = msgpack.packb(to_wire(canonical), use_bin_type=True, use_single_float=False)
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
    if expected is not None and expected not in _SPECS_BY_CLASS:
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
        raise DecodeError("payload", f"must be a msgpack map, got {_show(d)}")
    _check_schema(d)
    tag = d.get("type")
    spec = _SPECS.get(tag) if type(tag) is str else None
    if spec is None:
        problem = "missing" if "type" not in d else f"unknown message type {_show(tag)}"
        raise TypeTagError("type", problem)
    if expected is not None and spec.cls is not expected:
        raise TypeTagError("type", f"expected {expected.TYPE!r}, got {tag!r}")
    return _validate_map(d, spec)  # type: ignore[return-value]
