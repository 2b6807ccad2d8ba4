"""Zenoh key expressions, per robot cell.

Every key lives under ``hcbf/<cell>/`` so several cells (robot + person workspaces) can share
one Zenoh network without crosstalk, and so access-control rules and a monitor can match a
whole cell with ``hcbf/<cell>/**``. Services never spell a key by hand: they ask ``Keys``.

``Keys(cell).message_types`` maps each data key to the one message class that may be
published on it; a subscriber decodes with ``decode(payload, keys.message_type_for(key))`` so
a message of the wrong type on a key is rejected rather than misread.
"""

from __future__ import annotations

import re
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

__all__ = ["PREFIX", "SERVICES", "Keys"]

#: First chunk of every key expression of this project.
PREFIX: str = "hcbf"

#: The services of a cell; each declares a liveliness token ``Keys.liveliness(service)``.
SERVICES: tuple[str, ...] = ("perception", "controller", "safety", "robot_bridge")

# One key-expression chunk: no "/", no wildcards ("*", "$*", "**"), no Zenoh-reserved "#?".
_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")


def _check_name(value: object, what: str) -> str:
    if not isinstance(value, str) or not _NAME.fullmatch(value):
        raise ValueError(
            f"{what} must be 1-64 characters from [A-Za-z0-9_-] (one key-expression chunk, "
            f"no '/' or wildcards), got {value!r}"
        )
    return value


@dataclass(frozen=True, slots=True)
class Keys:
    """All key expressions of one robot cell, e.g. ``Keys("cell1").qdot_safe``."""

    cell: str

    def __post_init__(self) -> None:
        _check_name(self.cell, "cell")

    @property
    def root(self) -> str:
        """``hcbf/<cell>``: prefix of every key of this cell."""
        return f"{PREFIX}/{self.cell}"

    @property
    def body_parts(self) -> str:
        """Person as spheres (:class:`BodyParts`), from perception."""
        return f"{self.root}/perception/body_parts"

    @property
    def perception_status(self) -> str:
        """Perception health (:class:`PerceptionStatus`)."""
        return f"{self.root}/perception/status"

    @property
    def qdot_perf(self) -> str:
        """Unfiltered performance command (:class:`JointVelocityCommand`), from the controller."""
        return f"{self.root}/controller/qdot_perf"

    @property
    def qdot_safe(self) -> str:
        """Filtered command (:class:`JointVelocityCommand`): the only key that moves the robot."""
        return f"{self.root}/safety/qdot_safe"

    @property
    def safety_status(self) -> str:
        """Safety-filter diagnostics (:class:`SafetyStatus`)."""
        return f"{self.root}/safety/status"

    @property
    def robot_state(self) -> str:
        """Measured arm state (:class:`RobotState`), from the robot bridge."""
        return f"{self.root}/robot/state"

    @property
    def robot_recover(self) -> str:
        """Operator's request to clear a latched robot fault (:class:`RecoverRequest`)."""
        return f"{self.root}/robot/recover"

    def liveliness(self, service: str) -> str:
        """``hcbf/<cell>/alive/<service>``: liveliness token of one service (no payload)."""
        return f"{self.root}/alive/{_check_name(service, 'service')}"

    def instance(self, service: str, zid: str) -> str:
        """``hcbf/<cell>/alive/<service>/<zid>``: liveliness token of one *session* of a
        service. Zenoh reports two tokens on one key from two sessions as one, so whoever
        must count instances (the bridge: exactly one safety) watches these."""
        return f"{self.root}/alive/{_check_name(service, 'service')}/{_check_name(zid, 'zid')}"

    def instances(self, service: str) -> str:
        """``hcbf/<cell>/alive/<service>/*``: every session's instance token of ``service``."""
        return f"{self.root}/alive/{_check_name(service, 'service')}/*"

    @property
    def instances_all(self) -> str:
        """``hcbf/<cell>/alive/*/*``: every instance token of the cell."""
        return f"{self.root}/alive/*/*"

    def health(self, service: str) -> str:
        """``hcbf/<cell>/health/<service>``: the service's loop health (a queryable answering
        ``shared.health.Health`` as JSON; diagnostics outside the msgpack schema)."""
        return f"{self.root}/health/{_check_name(service, 'service')}"

    @property
    def health_all(self) -> str:
        """``hcbf/<cell>/health/*``: query every service's health at once."""
        return f"{self.root}/health/*"

    @property
    def liveliness_all(self) -> str:
        """``hcbf/<cell>/alive/*``: to watch every service's liveliness token."""
        return f"{self.root}/alive/*"

    @property
    def all(self) -> str:
        """``hcbf/<cell>/**``: everything of this cell (monitor, recorder, access rules)."""
        return f"{self.root}/**"

    @property
    def message_types(self) -> dict[str, type[Message]]:
        """Data key -> the message class published on it (liveliness keys carry none)."""
        return {
            self.body_parts: BodyParts,
            self.perception_status: PerceptionStatus,
            self.qdot_perf: JointVelocityCommand,
            self.qdot_safe: JointVelocityCommand,
            self.safety_status: SafetyStatus,
            self.robot_state: RobotState,
            self.robot_recover: RecoverRequest,
        }

    def message_type_for(self, key: str) -> type[Message]:
        """Message class for a concrete data key of this cell; ``KeyError`` if it has none."""
        try:
            return self.message_types[str(key)]
        except KeyError:
            raise KeyError(f"no message type is published on key {key!r} in cell {self.cell!r}") from None
