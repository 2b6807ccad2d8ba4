"""Key expressions: exact spelling, cell isolation, key -> message type."""

from __future__ import annotations

import dataclasses

import pytest

from shared.wire import (
    SERVICES,
    BodyParts,
    JointVelocityCommand,
    Keys,
    PerceptionStatus,
    RobotState,
    SafetyStatus,
)


def test_exact_key_expressions() -> None:
    k = Keys("cell1")
    assert k.body_parts == "hcbf/cell1/perception/body_parts"
    assert k.perception_status == "hcbf/cell1/perception/status"
    assert k.qdot_perf == "hcbf/cell1/controller/qdot_perf"
    assert k.qdot_safe == "hcbf/cell1/safety/qdot_safe"
    assert k.safety_status == "hcbf/cell1/safety/status"
    assert k.robot_state == "hcbf/cell1/robot/state"
    assert k.all == "hcbf/cell1/**"
    assert k.liveliness_all == "hcbf/cell1/alive/*"
    assert [k.liveliness(s) for s in SERVICES] == [
        "hcbf/cell1/alive/perception",
        "hcbf/cell1/alive/controller",
        "hcbf/cell1/alive/safety",
        "hcbf/cell1/alive/robot_bridge",
    ]


def test_services() -> None:
    assert SERVICES == ("perception", "controller", "safety", "robot_bridge")


def test_message_types() -> None:
    k = Keys("lab-2_B")
    assert k.message_type_for(k.body_parts) is BodyParts
    assert k.message_type_for(k.qdot_perf) is JointVelocityCommand
    assert k.message_type_for(k.qdot_safe) is JointVelocityCommand
    assert k.message_type_for(k.robot_state) is RobotState
    assert k.message_type_for(k.safety_status) is SafetyStatus
    assert k.message_type_for(k.perception_status) is PerceptionStatus
    assert len(k.message_types) == 7  # v2 added robot_recover
    for bad in (k.liveliness("safety"), Keys("other").robot_state, "hcbf/lab-2_B/robot", k.all):
        with pytest.raises(KeyError):
            k.message_type_for(bad)


def test_keys_are_distinct_and_under_the_cell() -> None:
    k = Keys("c")
    keys = list(k.message_types) + [k.liveliness(s) for s in SERVICES]
    assert len(set(keys)) == len(keys)
    assert all(key.startswith("hcbf/c/") for key in keys)
    other = Keys("c2")
    assert not set(keys) & (set(other.message_types) | {other.liveliness(s) for s in SERVICES})


BAD_NAMES = ["", "a/b", "a*", "**", "$*", "a b", "caf\u00e9", "x" * 65, "a?b", "a#b", None, 3]


@pytest.mark.parametrize("cell", BAD_NAMES)
def test_invalid_cell_rejected(cell: object) -> None:
    with pytest.raises(ValueError, match="cell"):
        Keys(cell)  # type: ignore[arg-type]


@pytest.mark.parametrize("service", ["", "a/b", "*", "x" * 65])
def test_invalid_service_rejected(service: str) -> None:
    with pytest.raises(ValueError, match="service"):
        Keys("c").liveliness(service)


def test_keys_is_frozen_and_hashable() -> None:
    k = Keys("c")
    with pytest.raises(dataclasses.FrozenInstanceError):
        k.cell = "d"  # type: ignore[misc]
    assert {k: 1}[Keys("c")] == 1
