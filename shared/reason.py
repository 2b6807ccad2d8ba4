"""A typed reason: what code branches on (``kind``) beside what people read (``detail``).

Code decides by ``kind``, a member of a ``StrEnum`` per concept (the watchdog's rejections,
the gate's, the safety service's stops); it never looks inside ``detail``. ``str(reason)`` is
the text that goes on the wire and into logs: ``detail``, or the kind's value when there is
no detail. The kind's value is a plain string (``StrEnum``), so counters keyed by it and
messages carrying it read as they always did.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Generic, TypeVar

__all__ = ["Reason"]

K = TypeVar("K", bound=StrEnum)


@dataclass(frozen=True)
class Reason(Generic[K]):
    """``kind``: which case (branch on it); ``detail``: the full human-readable text."""

    kind: K
    detail: str = ""

    @classmethod
    def noted(cls, kind: K, note: str) -> Reason[K]:
        """The common text form ``"<kind> (<note>)"``, e.g. ``"body parts stale (0.612 s)"``."""
        return cls(kind, f"{kind.value} ({note})")

    def __str__(self) -> str:
        return self.detail or self.kind.value
