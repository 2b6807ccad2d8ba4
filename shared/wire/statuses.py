"""The closed sets of words the wire carries: a safety cycle's status and the robot's mode.

Values are the wire strings themselves (StrEnum: a member *is* its string), so a decoded field
(a plain ``str``) compares equal to a member and the bytes on the wire are unchanged. Code
compares against members (``mode == RobotMode.FAULT``), never against literals.
"""

from __future__ import annotations

from enum import StrEnum

__all__ = ["RobotMode", "Status"]


class Status(StrEnum):
    """Outcome of one safety-filter cycle (``JointVelocityCommand.status`` from safety and
    ``SafetyStatus.status``)."""

    #: No constraint relaxed.
    OK = "ok"
    #: Some lower-priority constraint relaxed (delta > 0).
    RELAXED = "relaxed"
    #: Running on a fallback (e.g. stale input held conservatively).
    DEGRADED = "degraded"
    #: The QP failed and a fallback command was sent.
    INFEASIBLE = "infeasible"
    #: The command is a stop ramp.
    STOP = "stop"
    #: Zero velocity while waiting (e.g. for inputs at start-up).
    HOLD = "hold"


class RobotMode(StrEnum):
    """``RobotState.mode``. ``FAULT`` is latched: the bridge never resumes motion by itself
    (``hcbf robot recover`` clears it)."""

    #: Following commands.
    MOVING = "moving"
    #: Ramping down.
    STOPPING = "stopping"
    #: At rest.
    STOPPED = "stopped"
    #: Robot or backend fault.
    FAULT = "fault"
