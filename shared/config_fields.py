"""Ranges and choices declared once, beside each config field.

A config dataclass states a field's bounds where it declares the field::

    @dataclass
    class MonitorConfig:
        rate_hz: float = bounded(1.0, ge=0.1, le=100.0, unit="Hz")
        nice: int = bounded(10, ge=0, le=19)

:func:`bounded` is ``dataclasses.field`` with the bounds in its metadata; ``shared.config``'s
loader checks them for every loaded dataclass (before its ``validate()``) and names the file,
line, key path and the bad value. :func:`field_problem` is the same check for a dataclass built
without the loader, and :func:`check_bounds` raises it as a :class:`FieldError` (``FilterConfig``,
built from a safety section by ``services.safety.params``). Cross-field rules (``lo <= hi``, ``status_hz <=
rate_hz``) stay explicit ``validate()`` code.

The contract of a bound: a number must be finite (unless ``finite=False``), a whole number if
the field is an ``int``, and satisfy every given ``gt`` / ``ge`` / ``lt`` / ``le``; a value with
``choices`` must be one of them. ``None`` passes (an optional field's "unset"). For a list, tuple or dict the bound applies to every item
(value), reported as ``name[i]`` / ``name[key]``.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["Bounds", "FieldError", "bounded", "check_bounds", "field_problem"]

#: The metadata key a bounded field carries its :class:`Bounds` under.
BOUNDS = "hcbf.bounds"


class FieldError(ValueError):
    """A bad value of one dataclass field, found without the loader: ``field`` the field's name
    (``null_space_gain``), ``message`` the problem naming it or its item (``null_space_gain[1]
    must be >= 0, got -1``), ``prefix`` the path of its section (``controller.``). Callers read
    these, never the text: ``str`` is ``prefix + message``."""

    def __init__(self, field: str, message: str, prefix: str = "") -> None:
        super().__init__(f"{prefix}{message}")
        self.field = field
        self.message = message
        self.prefix = prefix


def _num(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


@dataclass(frozen=True)
class Bounds:
    """The allowed values of one field (see the module docstring)."""

    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    choices: tuple[Any, ...] | None = None
    finite: bool = True
    #: Shown after the range, e.g. "s" or "Hz".
    unit: str = ""
    #: Why the range is what it is, shown after it: "(the FR3's limit)".
    note: str = ""

    def describe(self) -> str:
        """``in (0, 10] s``, ``>= 0``, ``one of 'a', 'b'``."""
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        lo = self.gt if self.gt is not None else self.ge
        hi = self.lt if self.lt is not None else self.le
        unit = f" {self.unit}" if self.unit else ""
        if lo is not None and hi is not None:
            left = "(" if self.gt is not None else "["
            right = ")" if self.lt is not None else "]"
            return f"in {left}{_num(lo)}, {_num(hi)}{right}{unit}"
        if lo is not None:
            return f"{'>' if self.gt is not None else '>='} {_num(lo)}{unit}"
        if hi is not None:
            return f"{'<' if self.lt is not None else '<='} {_num(hi)}{unit}"
        return "a finite number"

    def problem(self, value: Any, integer: bool = False) -> str | None:
        """Why ``value`` is not allowed (``must be in (0, 10] s, got -1``), or ``None``."""
        if value is None:
            return None
        note = f" {self.note}" if self.note else ""
        if self.choices is not None:
            return None if value in self.choices else f"must be {self.describe()}{note}, got {value!r}"
        kind = "a whole number" if integer else "a number"
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or (
            integer and not isinstance(value, numbers.Integral)
        ):
            return f"must be {kind} {self.describe()}{note}, got {value!r}"
        ok = (not self.finite or math.isfinite(value)) and not (
            (self.gt is not None and not value > self.gt)
            or (self.ge is not None and not value >= self.ge)
            or (self.lt is not None and not value < self.lt)
            or (self.le is not None and not value <= self.le)
        )
        if ok:
            return None
        finite = "a finite number " if self.finite and not math.isfinite(value) else ""
        return f"must be {finite}{self.describe()}{note}, got {value!r}"


def bounded(
    default: Any = dataclasses.MISSING,
    *,
    default_factory: Any = dataclasses.MISSING,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    choices: Sequence[Any] | None = None,
    finite: bool = True,
    unit: str = "",
    note: str = "",
) -> Any:
    """``dataclasses.field(default=..., metadata={BOUNDS: Bounds(...)})``."""
    bounds = Bounds(gt, ge, lt, le, tuple(choices) if choices is not None else None, finite, unit, note)
    return dataclasses.field(default=default, default_factory=default_factory, metadata={BOUNDS: bounds})


def _items(name: str, value: Any) -> list[tuple[str, Any]]:
    if isinstance(value, Mapping):
        return [(f"{name}[{k}]", v) for k, v in value.items()]
    if isinstance(value, (list, tuple)):
        return [(f"{name}[{i}]", v) for i, v in enumerate(value)]
    return [(name, value)]


def _first_problem(obj: Any) -> tuple[str, str, str] | None:
    """``(field, item, problem)`` of the first bounded field of ``obj`` out of its bounds."""
    for f in dataclasses.fields(obj):
        bounds = f.metadata.get(BOUNDS)
        if bounds is None:
            continue
        integer = f.type in (int, "int")
        for name, value in _items(f.name, getattr(obj, f.name)):
            problem = bounds.problem(value, integer)
            if problem is not None:
                return f.name, name, problem
    return None


def field_problem(obj: Any) -> tuple[str, str] | None:
    """``(field, problem)`` for the first bounded field of the dataclass ``obj`` out of its bounds.

    ``field`` is the field's name (``beta[1]`` for an item); nested dataclasses are not visited
    (the loader visits every level itself).
    """
    found = _first_problem(obj)
    return None if found is None else (found[1], found[2])


def check_bounds(obj: Any, prefix: str = "") -> None:
    """Raise :class:`FieldError` (``"<prefix><field> must be ..."``) for the first field out of
    its bounds."""
    found = _first_problem(obj)
    if found is not None:
        field, item, problem = found
        raise FieldError(field, f"{item} {problem}", prefix)
