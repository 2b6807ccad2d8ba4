"""Per-message-type bounds a subscriber enforces BEFORE decoding: size and rate.

A payload larger than ``max_bytes`` is dropped unread (no msgpack parsing: a 1 MiB map of
empty maps took ~325 ms to reject); more than ``burst`` samples above ``max_rate_hz`` are
dropped and counted (token bucket), so a flood costs a length check per sample and never the
decoding. Limits are several times the largest legitimate message / the nominal rate
(docs/wire.md); ``tests/unit/test_limits.py`` checks that the worst legal message fits.
"""

from __future__ import annotations

from dataclasses import dataclass

from .messages import (
    BodyParts,
    JointVelocityCommand,
    Message,
    PerceptionStatus,
    RecoverRequest,
    RobotState,
    SafetyStatus,
)

__all__ = ["LIMITS", "Limit", "limit_for"]


@dataclass(frozen=True, slots=True)
class Limit:
    max_bytes: int
    max_rate_hz: float
    burst: int


LIMITS: dict[type[Message], Limit] = {
    # A 7-joint command is ~310 B; 768 B leaves room for every optional field, well under 1 KiB.
    JointVelocityCommand: Limit(768, 2000.0, 100),       # qdot_safe 250 Hz + frames, qdot_perf 100 Hz
    RobotState: Limit(8 * 1024, 2000.0, 100),             # ~400 B; fault text up to 4096 chars
    BodyParts: Limit(64 * 1024, 240.0, 30),               # MAX_PARTS parts with 64-char names ~ 48 KiB; 60 Hz
    SafetyStatus: Limit(96 * 1024, 200.0, 20),            # per-part dicts bounded by MAX_PARTS; 20 Hz
    PerceptionStatus: Limit(16 * 1024, 50.0, 10),         # 1 Hz
    RecoverRequest: Limit(8 * 1024, 10.0, 3),             # a person pressing a button
}


def limit_for(cls: type[Message]) -> Limit:
    return LIMITS[cls]
