"""The kinds of reason a message's reason field starts with.

``SafetyStatus.stop_reason`` is free text on the wire (docs/wire.md); it begins with one of
these values, and the safety service branches on the kind, never on the text. A detail may
follow: ``"<kind> (<detail>)"`` (e.g. ``"body parts stale (0.612 s)"``), or for a filter error
``"filter error: <exception>"``.
"""

from __future__ import annotations

from enum import StrEnum

__all__ = ["StopKind"]


class StopKind(StrEnum):
    """Why the safety service sent a controlled stop (zero velocity) instead of the filter's answer."""

    #: Non-advancing body-part sequence numbers seen lately: two publishers on body_parts.
    SECOND_PUBLISHER = "two publishers on body_parts"
    #: The bridge reports mode ``fault``: the robot is not following commands.
    ROBOT_FAULT = "robot fault"
    #: The robot state is too old, or the bridge flags it stale (not a measurement).
    ROBOT_STATE_STALE = "robot state stale"
    ROBOT_STATE_MISSING = "robot state missing"
    #: Body parts are required and none has arrived yet.
    NO_BODY_PARTS = "no body parts received yet"
    #: Body-part data older than ``body_parts_hard_s``.
    BODY_PARTS_STALE = "body parts stale"
    #: The filter raised; nothing unfiltered is ever sent.
    FILTER_ERROR = "filter error"
    #: The safety service is shutting down (its last command).
    SHUTDOWN = "safety service stopping"
