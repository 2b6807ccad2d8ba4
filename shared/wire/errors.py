"""Typed errors for the wire format.

Every failure to read or write a message raises a subclass of :class:`WireError` (itself a
``ValueError``), so a subscriber can guard its callback with a single ``except WireError``,
count the bad message and carry on: a malformed payload must never crash a service, and must
never be half-used either.

Each error carries ``field`` (a path such as ``"positions[3][1]"``, ``"radii"``, ``"schema"`` or
``""`` for the payload as a whole), ``problem`` (what is wrong with it) and ``msg_type`` (the
type tag, when known), so logs and counters can say *what* was wrong without parsing text.
"""

from __future__ import annotations

__all__ = [
    "WireError",
    "DecodeError",
    "PayloadTooLargeError",
    "SchemaVersionError",
    "ValidationError",
    "TypeTagError",
    "MissingFieldError",
]


class WireError(ValueError):
    """Base class of every wire error (a ``ValueError``)."""

    def __init__(self, field: str, problem: str, msg_type: str | None = None) -> None:
        self.field = field
        self.problem = problem
        self.msg_type = msg_type
        super().__init__(field, problem, msg_type)

    def __str__(self) -> str:
        where = ".".join(p for p in (self.msg_type, self.field) if p)
        return f"{where}: {self.problem}" if where else self.problem

    def __repr__(self) -> str:
        name = type(self).__name__
        return f"{name}(field={self.field!r}, problem={self.problem!r}, msg_type={self.msg_type!r})"


class DecodeError(WireError):
    """The payload is not a msgpack map at all (wrong Python type, corrupt bytes, not a map)."""


class PayloadTooLargeError(DecodeError):
    """The payload is larger than :data:`~shared.wire.codec.MAX_PAYLOAD_BYTES`; it is not parsed."""


class SchemaVersionError(WireError):
    """The ``schema`` field is missing, not an integer, or a version this code does not speak."""


class ValidationError(WireError):
    """The map parsed, but a field is missing, unknown, of the wrong type, shape or range."""


class TypeTagError(ValidationError):
    """The ``type`` tag is missing, unknown, or not the type the caller expected."""


class MissingFieldError(ValidationError):
    """A required field is absent."""
