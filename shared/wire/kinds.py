"""Wire kinds: what one message field may hold on the wire, declared once beside the field.

A message dataclass declares each field with :func:`wire`, e.g.::

    radii: np.ndarray = wire(FloatVec(PER_PART, lo=0.0))  # (k,) m

and :mod:`shared.wire.codec` derives both directions from the kinds, generically:

* ``check(v, name, got)``: a raw decoded msgpack value -> the canonical in-memory value (numpy
  ``float64``/``int64`` arrays, dicts sorted by key), or :class:`ValidationError` naming the
  field (``name``, or an element path such as ``positions[3][1]``). ``got`` holds the fields
  already checked, for rules that refer to another field (:class:`Size` ``like``,
  :class:`By`).
* ``write(v, name, got)``: an in-memory value (numpy arrays and scalars, lists, tuples) -> the
  canonical wire value (plain Python, floats always ``float``) through the same checks, so
  anything ``write`` returns, ``check`` accepts and maps back to the same value.

The checks test ``type()`` exactly, so ``bool`` never passes for an int or a float and a ``str``
never for a number (``decode`` must reject e.g. ``True`` or ``"0.1"`` inside a float array);
integers are accepted where floats are expected (some encoders write ``1.0`` as ``1``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from itertools import chain
from typing import Any

import numpy as np

from .errors import ValidationError

__all__ = [
    "INT64_MAX",
    "MAX_NAME_LEN",
    "MAX_KEY_LEN",
    "MAX_TEXT_LEN",
    "MAX_DICT_ENTRIES",
    "Kind",
    "Int",
    "Float",
    "Bool",
    "Str",
    "By",
    "Size",
    "FloatVec",
    "FloatRows",
    "IntVec",
    "StrList",
    "Map",
    "wire",
    "kind_of",
    "plain",
    "show",
]

INT64_MAX = (1 << 63) - 1
MAX_NAME_LEN = 64  # body-part / keypoint names, frame, source, mode, backend
MAX_KEY_LEN = 256  # keys of stale / bad_messages (may be key expressions)
MAX_TEXT_LEN = 4096  # free text: detail, stop_reason, fault, reason
MAX_DICT_ENTRIES = 256

_NUM = frozenset((float, int))  # bool is not int here: checks use type(), not isinstance()
_SCALARS = frozenset((str, int, float, bool, type(None)))
_METADATA_KEY = "wire"


def show(v: Any) -> str:
    """Short description of a bad value for an error message (hostile values can be huge)."""
    if type(v) in (float, int, bool) or v is None:
        return repr(v)
    if type(v) is str:
        return repr(v) if len(v) <= 40 else repr(v[:40]) + "..."
    return type(v).__name__


def plain(x: Any) -> Any:
    """numpy -> plain Python, recursively, without judging types (the kinds do that); a StrEnum
    member (``shared.wire.statuses``) -> its value, so it goes on the wire as the same bytes."""
    t = type(x)
    if t in _SCALARS:
        return x
    if t is np.ndarray:
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, StrEnum):
        return x.value
    if isinstance(x, (list, tuple)):
        return [plain(e) for e in x]
    if isinstance(x, dict):
        return {(k.item() if isinstance(k, np.generic) else k): plain(v) for k, v in x.items()}
    if isinstance(x, np.ndarray):
        return x.tolist()
    return x


class Kind:
    """Base of the wire kinds. Subclasses implement ``check``; ``write`` defaults to
    ``check`` of the plain value (right wherever the canonical value is already plain)."""

    __slots__ = ()

    def refs(self) -> tuple[str, ...]:
        """Names of the fields this kind's rule refers to (checked before it)."""
        return ()

    def check(self, v: Any, name: str, got: Mapping[str, Any]) -> Any:
        raise NotImplementedError

    def write(self, v: Any, name: str, got: Mapping[str, Any]) -> Any:
        return self.check(plain(v), name, got)


# ---------------------------------------------------------------------------------- scalars


@dataclass(frozen=True, slots=True)
class Int(Kind):
    """An integer in ``lo..hi`` (default: a non-negative int64, e.g. a stamp or a counter)."""

    lo: int = 0
    hi: int = INT64_MAX

    def check(self, v: Any, name: str, got: Mapping[str, Any] | None = None) -> int:
        if type(v) is int and self.lo <= v <= self.hi:
            return v
        if type(v) is not int:
            raise ValidationError(name, f"must be an integer, got {show(v)}")
        if v < self.lo:
            raise ValidationError(name, f"must be >= {self.lo}, got {v}")
        if v > self.hi:
            raise ValidationError(name, f"must be <= {self.hi}, got {v}")
        return v


@dataclass(frozen=True, slots=True)
class Float(Kind):
    """A finite number, optionally in ``[lo, hi]``; an integer is read as its float."""

    lo: float | None = None
    hi: float | None = None

    def check(self, v: Any, name: str, got: Mapping[str, Any] | None = None) -> float:
        t = type(v)
        if t is int:
            v = float(v)
        elif t is not float:
            raise ValidationError(name, f"must be a number, got {show(v)}")
        elif not math.isfinite(v):
            raise ValidationError(name, f"must be finite, got {v!r}")
        if self.lo is not None and v < self.lo:
            raise ValidationError(name, f"must be >= {self.lo}, got {v!r}")
        if self.hi is not None and v > self.hi:
            raise ValidationError(name, f"must be <= {self.hi}, got {v!r}")
        return v


@dataclass(frozen=True, slots=True)
class Bool(Kind):
    """``true`` or ``false`` (never 0 / 1)."""

    def check(self, v: Any, name: str, got: Mapping[str, Any] | None = None) -> bool:
        if type(v) is not bool:
            raise ValidationError(name, f"must be a boolean, got {show(v)}")
        return v


@dataclass(frozen=True, slots=True)
class By:
    """Choices that depend on another field: ``choices[value of field of]``."""

    of: str
    choices: Mapping[str, tuple[str, ...]]


@dataclass(frozen=True, slots=True)
class Str(Kind):
    """One of ``choices`` (a tuple, or :class:`By` another field), else a string of
    1..``max_len`` characters (0.. with ``allow_empty``)."""

    choices: tuple[str, ...] | By | None = None
    max_len: int = MAX_NAME_LEN
    allow_empty: bool = False

    def refs(self) -> tuple[str, ...]:
        return (self.choices.of,) if type(self.choices) is By else ()

    def check(self, v: Any, name: str, got: Mapping[str, Any] | None = None) -> str:
        if type(v) is not str:
            raise ValidationError(name, f"must be a string, got {show(v)}")
        choices = self.choices
        if choices is not None:
            if type(choices) is By:
                choices = choices.choices[got[choices.of]]  # type: ignore[index]
            if v not in choices:
                raise ValidationError(name, f"must be one of {', '.join(map(repr, choices))}; got {show(v)}")
        elif not v and not self.allow_empty:
            raise ValidationError(name, "must not be empty")
        elif len(v) > self.max_len:
            raise ValidationError(name, f"must be at most {self.max_len} characters, got {len(v)}")
        return v


# ----------------------------------------------------------------------------------- arrays


@dataclass(frozen=True, slots=True)
class Size:
    """How many entries an array has: exactly ``n``, as many as field ``like`` has, or
    ``lo..hi``; ``why`` says where that comes from, in errors."""

    why: str
    n: int | None = None
    like: str | None = None
    lo: int = 0
    hi: int = INT64_MAX

    def refs(self) -> tuple[str, ...]:
        return (self.like,) if self.like else ()

    def items(self, v: Any, name: str, got: Mapping[str, Any]) -> list:
        """``v`` if it is an array of the right size, else :class:`ValidationError`."""
        if type(v) is not list:
            raise ValidationError(name, f"must be an array, got {show(v)}")
        n = self.n if self.like is None else len(got[self.like])
        if n is not None:
            if len(v) != n:
                raise ValidationError(name, f"must have {n} entries ({self.why}), got {len(v)}")
        elif not self.lo <= len(v) <= self.hi:
            raise ValidationError(name, f"must have {self.lo}..{self.hi} entries ({self.why}), got {len(v)}")
        return v


class _Sized(Kind):
    """An array kind: its :class:`Size` may refer to another field."""

    __slots__ = ()
    size: Size

    def refs(self) -> tuple[str, ...]:
        return self.size.refs()


def _first_non_number(items: list, name: str) -> ValidationError:
    for i, x in enumerate(items):
        if type(x) not in _NUM:
            return ValidationError(f"{name}[{i}]", f"must be a number, got {show(x)}")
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


@dataclass(frozen=True, slots=True)
class FloatVec(_Sized):
    """A ``(n,)`` float64 vector of finite values, optionally in ``[lo, hi]``."""

    size: Size
    lo: float | None = None
    hi: float | None = None

    def _items(self, v: Any, name: str, got: Mapping[str, Any]) -> tuple[list, set]:
        items = self.size.items(v, name, got)
        types = set(map(type, items))
        if not types <= _NUM:
            raise _first_non_number(items, name)
        lo, hi = self.lo, self.hi
        # Plain-Python fast path (these lists are short): a sum is finite iff every term is
        # finite, barring overflow, and min/max are exact; numpy only locates the culprit.
        if not math.isfinite(sum(items, 0.0)) or (
            items and ((lo is not None and min(items) < lo) or (hi is not None and max(items) > hi))
        ):
            _check_values(np.array(items, dtype=np.float64), name, lo, hi)
        return items, types

    def check(self, v: Any, name: str, got: Mapping[str, Any]) -> np.ndarray:
        return np.array(self._items(v, name, got)[0], dtype=np.float64)

    def write(self, v: Any, name: str, got: Mapping[str, Any]) -> list[float]:
        items, types = self._items(plain(v), name, got)
        return items if int not in types else np.array(items, dtype=np.float64).tolist()


@dataclass(frozen=True, slots=True)
class FloatRows(_Sized):
    """A ``(rows, cols)`` float64 matrix of finite values, an array of rows on the wire."""

    size: Size
    cols: int = 3

    def _rows(self, v: Any, name: str, got: Mapping[str, Any]) -> tuple[list, np.ndarray, set]:
        items = self.size.items(v, name, got)
        cols = self.cols
        # Whole-array checks in C first (map/set); walk row by row only to name the culprit.
        if items and (set(map(type, items)) != {list} or set(map(len, items)) != {cols}):
            for i, row in enumerate(items):
                if type(row) is not list or len(row) != cols:
                    what = f"{len(row)} entries" if type(row) is list else show(row)
                    raise ValidationError(f"{name}[{i}]", f"must be an array of {cols} numbers, got {what}")
        types = set(map(type, chain.from_iterable(items)))
        if not types <= _NUM:
            for i, row in enumerate(items):
                if not set(map(type, row)) <= _NUM:
                    raise _first_non_number(row, f"{name}[{i}]")
        arr = np.fromiter(chain.from_iterable(items), dtype=np.float64, count=len(items) * cols)
        arr = arr.reshape(len(items), cols)
        _check_values(arr, name, None, None)
        return items, arr, types

    def check(self, v: Any, name: str, got: Mapping[str, Any]) -> np.ndarray:
        return self._rows(v, name, got)[1]

    def write(self, v: Any, name: str, got: Mapping[str, Any]) -> list[list[float]]:
        items, arr, types = self._rows(plain(v), name, got)
        return items if int not in types else arr.tolist()


@dataclass(frozen=True, slots=True)
class IntVec(_Sized):
    """A ``(n,)`` int64 vector with every entry in ``lo..hi``."""

    size: Size
    lo: int = 0
    hi: int = INT64_MAX

    def _items(self, v: Any, name: str, got: Mapping[str, Any]) -> list[int]:
        items = self.size.items(v, name, got)
        if not set(map(type, items)) <= {int}:
            for i, x in enumerate(items):
                if type(x) is not int:
                    raise ValidationError(f"{name}[{i}]", f"must be an integer, got {show(x)}")
        if items and (min(items) < self.lo or max(items) > self.hi):
            element = Int(self.lo, self.hi)
            for i, x in enumerate(items):
                element.check(x, f"{name}[{i}]")
        return items

    def check(self, v: Any, name: str, got: Mapping[str, Any]) -> np.ndarray:
        return np.array(self._items(v, name, got), dtype=np.int64)

    def write(self, v: Any, name: str, got: Mapping[str, Any]) -> list[int]:
        return self._items(plain(v), name, got)


_NAME = Str()


@dataclass(frozen=True, slots=True)
class StrList(_Sized):
    """An array of names, each 1..MAX_NAME_LEN characters."""

    size: Size

    def check(self, v: Any, name: str, got: Mapping[str, Any]) -> list[str]:
        items = self.size.items(v, name, got)
        if items and (
            set(map(type, items)) != {str} or min(map(len, items)) == 0 or max(map(len, items)) > MAX_NAME_LEN
        ):
            for i, s in enumerate(items):
                _NAME.check(s, f"{name}[{i}]")
        return list(items)


@dataclass(frozen=True, slots=True)
class Map(Kind):
    """A map of at most ``max_entries`` ``key -> value``, sorted by key (keys are one type)."""

    key: Int | Str
    value: Kind
    max_entries: int = MAX_DICT_ENTRIES

    def check(self, v: Any, name: str, got: Mapping[str, Any]) -> dict:
        if type(v) is not dict:
            raise ValidationError(name, f"must be a map, got {show(v)}")
        if len(v) > self.max_entries:
            raise ValidationError(name, f"must have at most {self.max_entries} entries, got {len(v)}")
        key, value = self.key.check, self.value.check
        out = {}
        for k, x in v.items():
            path = f"{name}[{show(k)}]"
            out[key(k, path, got)] = value(x, path, got)
        return dict(sorted(out.items()))  # canonical order


# ------------------------------------------------------------------------------ declaration


def wire(kind: Kind, **field_args: Any) -> Any:
    """A dataclass field carrying its wire kind: ``x: float = wire(Float(lo=0.0), default=0.0)``.

    ``field_args`` go to :func:`dataclasses.field` (``default``, ``default_factory``).
    """
    return dataclasses.field(metadata={_METADATA_KEY: kind}, **field_args)


def kind_of(f: dataclasses.Field) -> Kind | None:
    """The wire kind a dataclass field was declared with, or None."""
    return f.metadata.get(_METADATA_KEY)
