"""Canonical example messages and the golden test vectors made from them.

``tests/vectors/wire_v<SCHEMA_VERSION>/`` holds, per example, ``<name>.msgpack`` (the exact
bytes ``encode`` produces) and ``<name>.json`` (the same wire map as JSON, for humans and for
implementations in other languages). ``tests/unit/test_wire_vectors.py`` fails when encoding
the examples no longer gives those bytes: changing the format is then a deliberate step
(new schema version, new directory), never an accident.

Regenerate (only after such a decision)::

    python -m shared.wire.vectors            # refuses to overwrite different files
    python -m shared.wire.vectors --force    # overwrite
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from .codec import encode, to_wire, validate
from .messages import (
    SCHEMA_VERSION,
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
    "VECTOR_DIR_NAME",
    "default_vector_dir",
    "example_messages",
    "many_parts",
    "vector_files",
    "write_vectors",
]

#: Directory name of the vectors of this schema version.
VECTOR_DIR_NAME = f"wire_v{SCHEMA_VERSION}"

_STAMP = 1_700_000_000_123_456_789  # fixed, so the bytes are reproducible
_Q_HOME = [0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398]


def default_vector_dir() -> Path:
    """``tests/vectors/wire_v<N>`` in this repository checkout."""
    return Path(__file__).resolve().parents[2] / "tests" / "vectors" / VECTOR_DIR_NAME


def example_messages() -> dict[str, Message]:
    """The canonical examples, by vector name: at least one per message type, with values
    chosen to exercise the format (negative numbers, whole-number floats, empty and non-empty
    optional arrays, integer map keys, large time stamps)."""
    parts = BodyParts(
        header=Header(stamp_ns=_STAMP, seq=42, frame="base"),
        names=["head", "torso", "left_hand", "right_hand"],
        track_ids=np.array([3, 3, 3, 3]),
        positions=np.array([[0.6, 0.1, 1.45], [0.65, 0.05, 1.1], [0.4, 0.3, 0.95], [0.45, -0.25, 0.9]]),
        velocities=np.array([[0.0, 0.0, 0.0], [-0.01, 0.0, 0.0], [-0.2, 0.05, 0.0], [-0.1, -0.02, 0.01]]),
        radii=np.array([0.12, 0.2, 0.08, 0.08]),
        priorities=np.array([0, 2, 1, 1]),
        ages_s=np.array([0.0, 0.016, 0.016, 0.1]),
        confidences=np.array([0.98, 1.0, 0.87, 0.5]),
        keypoints=np.array([[0.6, 0.1, 1.5], [0.41, 0.31, 0.96], [0.46, -0.24, 0.91]]),
        keypoint_names=["NOSE", "LEFT_WRIST", "RIGHT_WRIST"],
    )
    no_person = BodyParts(
        header=Header(stamp_ns=_STAMP, seq=0, frame="base"),
        names=[],
        track_ids=np.zeros(0, dtype=np.int64),
        positions=np.zeros((0, 3)),
        velocities=np.zeros((0, 3)),
        radii=np.zeros(0),
        priorities=np.zeros(0, dtype=np.int64),
        ages_s=np.zeros(0),
        confidences=np.zeros(0),
    )
    perf = JointVelocityCommand(
        header=Header(stamp_ns=_STAMP + 2_000_000, seq=1000, frame="base"),
        qdot=np.array([0.1, -0.2, 0.05, 0.3, 0.0, -0.15, 0.25]),
        source="controller",
        state_stamp_ns=_STAMP + 1_000_000,
        p_des=np.array([0.5, 0.0, 0.6]),
        pdot_des=np.array([0.0, 0.05, -0.02]),
    )
    safe = JointVelocityCommand(
        header=Header(stamp_ns=_STAMP + 2_300_000, seq=997, frame="base"),
        qdot=np.array([0.08, -0.18, 0.04, 0.25, 0.0, -0.12, 0.2]),
        source="safety",
        status="relaxed",
        body_parts_stamp_ns=_STAMP,
        state_stamp_ns=_STAMP + 1_000_000,
        perf_seq=1000,
    )
    state = RobotState(
        header=Header(stamp_ns=_STAMP + 1_000_000, seq=123456, frame="base"),
        q=np.array(_Q_HOME),
        dq=np.array([0.0, 0.001, -0.002, 0.0, 0.0, 0.0, 0.0]),
        ee_position=np.array([0.307, 0.0, 0.5903]),
        mode="moving",
        command_age_s=0.0012,
        backend="sim",
        last_command_stamp_ns=_STAMP - 700_000,
        last_body_parts_stamp_ns=_STAMP - 16_600_000,
        stale=False,
        fault="",
        clock_offset_s=-0.00035,
    )
    faulted = RobotState(
        header=Header(stamp_ns=_STAMP + 5_000_000, seq=123460, frame="base"),
        q=np.array(_Q_HOME),
        dq=np.zeros(7),
        ee_position=np.array([0.307, 0.0, 0.5903]),
        mode="fault",
        command_age_s=0.004,
        backend="franky",
        last_command_stamp_ns=_STAMP - 700_000,
        last_body_parts_stamp_ns=_STAMP - 16_600_000,
        stale=True,
        fault="ControlException: joint_motion_generator_acceleration_discontinuity",
        clock_offset_s=0.0021,
    )
    status = SafetyStatus(
        header=Header(stamp_ns=_STAMP + 2_300_000, seq=997, frame="base"),
        mode="hcbf",
        status="relaxed",
        deltas={0: 0.0, 1: 0.0, 2: 0.031},
        min_h={"head": 0.42, "left_hand": -0.003, "right_hand": 0.11, "torso": 0.3},
        solve_us=161.5,
        iterations=7,
        stale={"body_parts": False, "qdot_perf": False, "robot_state": False},
        bad_messages={"hcbf/cell1/perception/body_parts": 2},
        stop_reason="",
        stage="primary",
        margins={"head": 0.064, "left_hand": 0.08, "right_hand": 0.08, "torso": 0.064},
        environment_min_h={"table": 0.21},
    )
    recover = RecoverRequest(
        header=Header(stamp_ns=_STAMP + 9_000_000, seq=0, frame="base"),
        reason="reflex cleared after inspection",
    )
    perception = PerceptionStatus(
        header=Header(stamp_ns=_STAMP, seq=42, frame="base"),
        source="sim",
        fps=59.9,
        stale=False,
        people=1,
        bad_frames=0,
        detail="simulated person, scenario medium",
    )
    return {
        "body_parts": parts,
        "body_parts_empty": no_person,
        "qdot_perf": perf,
        "qdot_safe": safe,
        "robot_state": state,
        "robot_state_fault": faulted,
        "recover_request": recover,
        "safety_status": status,
        "perception_status": perception,
    }


def many_parts(k: int, seq: int = 0) -> BodyParts:
    """A deterministic BodyParts with ``k`` parts (for size limits and benchmarks)."""
    i = np.arange(k, dtype=np.float64)
    pos = np.stack([0.5 + 0.001 * i, -0.2 + 0.002 * i, 1.0 + 0.0005 * i], axis=1)
    return BodyParts(
        header=Header(stamp_ns=_STAMP, seq=seq),
        names=[f"part_{j}" for j in range(k)],
        track_ids=np.arange(k, dtype=np.int64) // 34,
        positions=pos,
        velocities=np.full((k, 3), 0.01),
        radii=np.full(k, 0.05),
        priorities=np.arange(k, dtype=np.int64) % 16,
        ages_s=np.zeros(k),
        confidences=np.full(k, 0.9),
        keypoints=pos.copy(),
        keypoint_names=[f"kp_{j}" for j in range(k)],
    )


def _json_document(name: str, msg: Message) -> dict[str, Any]:
    return {
        "name": name,
        "class": type(msg).__name__,
        "note": "'wire' is the decoded msgpack map; JSON turns integer map keys (deltas) into strings",
        "wire": to_wire(validate(msg)),
    }


def vector_files(name: str, msg: Message) -> dict[str, bytes]:
    """File name -> exact content of the two vector files for one example."""
    text = json.dumps(_json_document(name, msg), indent=2, allow_nan=False) + "\n"
    return {f"{name}.msgpack": encode(msg), f"{name}.json": text.encode()}


def write_vectors(directory: str | Path, *, force: bool = True) -> list[Path]:
    """Write every example's vector files into ``directory`` (created if needed).

    With ``force=False`` an existing file whose content differs is not overwritten and a
    ``FileExistsError`` lists them: regenerating golden vectors should be on purpose.
    """
    out = Path(directory)
    files: dict[str, bytes] = {}
    for name, msg in example_messages().items():
        files.update(vector_files(name, msg))
    if not force:
        changed = sorted(
            fn for fn, data in files.items() if (out / fn).exists() and (out / fn).read_bytes() != data
        )
        if changed:
            raise FileExistsError(f"would change golden vectors in {out}: {', '.join(changed)} (use force)")
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for fn, data in files.items():
        (out / fn).write_bytes(data)
        written.append(out / fn)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m shared.wire.vectors", description="Write the golden vectors."
    )
    parser.add_argument("directory", nargs="?", default=str(default_vector_dir()))
    parser.add_argument("--force", action="store_true", help="overwrite vector files whose content changed")
    args = parser.parse_args(argv)
    try:
        paths = write_vectors(args.directory, force=args.force)
    except FileExistsError as e:
        print(e, file=sys.stderr)
        return 1
    print(f"wrote {len(paths)} files to {args.directory}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
