"""Body model: keypoints -> prioritised spheres (coverage, priorities, fallbacks, errors)."""

from __future__ import annotations

import numpy as np
import pytest

from services.perception.body_model import KEYPOINTS, BodyModel, load_body_model
from services.perception.sources import SourceError
from services.perception.tracking import TrackedPerson
from shared.wire import BodyParts, decode, encode

# A standing person facing the robot (base frame, m).
POSE = {
    "head": [1.0, 0.0, 1.65], "nose": [0.92, 0.0, 1.63], "neck": [1.0, 0.0, 1.48], "chest": [1.0, 0.0, 1.35],
    "pelvis": [1.0, 0.0, 1.0], "left_shoulder": [1.0, 0.2, 1.45], "right_shoulder": [1.0, -0.2, 1.45],
    "left_elbow": [0.9, 0.25, 1.2], "right_elbow": [0.9, -0.25, 1.2], "left_wrist": [0.7, 0.2, 1.1],
    "right_wrist": [0.7, -0.2, 1.1], "left_hand": [0.63, 0.2, 1.08], "right_hand": [0.63, -0.2, 1.08],
    "left_handtip": [0.55, 0.2, 1.06], "right_handtip": [0.55, -0.2, 1.06],
    "left_hip": [1.0, 0.12, 1.0], "right_hip": [1.0, -0.12, 1.0],
}


def person(missing=(), velocity=(0.0, 0.0, 0.0), track_id=0):
    pos = np.array([POSE[k] for k in KEYPOINTS], dtype=np.float64)
    valid = np.array([k not in missing for k in KEYPOINTS])
    pos[~valid] = np.nan
    vel = np.tile(np.asarray(velocity, dtype=np.float64), (len(KEYPOINTS), 1))
    ages = np.where(valid, 0.02, 0.0)
    return TrackedPerson(track_id, pos, vel, ages, np.where(valid, 0.9, 0.0), valid)


def test_default_model_priorities_follow_body_region_sensitivity():
    model = load_body_model()
    prio = {p.name: p.priority for p in model.parts}
    assert prio["head"] == 0  # strict
    assert max(prio.values()) == prio["left_hand"] == prio["right_hand"]  # hands lowest
    assert prio["head"] < prio["torso"] <= prio["left_upper_arm"] < prio["left_hand"]
    frame = model.spheres(123, [person()])
    assert frame.names[0] == "head" and frame.priorities[0] == 0
    assert {"torso_0", "torso_1", "torso_2", "left_hand_0", "right_forearm_1"} <= set(frame.names)
    decode(encode(frame), BodyParts)  # a valid wire message


def test_spheres_cover_every_segment_capsule():
    """Every point of each segment lies inside the union of the part's spheres, ``radius`` deep."""
    model = load_body_model()
    frame = model.spheres(1, [person()])
    for part in model.parts:
        if len(part.keypoints) < 2:
            continue
        a, b = np.array(POSE[part.keypoints[0]]), np.array(POSE[part.keypoints[-1]])
        idx = [frame.names.index(n) for n in part.sphere_names()]
        c, r = frame.positions[idx], frame.radii[idx]
        for s in np.linspace(0, 1, 101):
            p = a + s * (b - a)
            assert np.min(np.linalg.norm(c - p, axis=1) - r) <= -part.radius + 1e-9, part.name


def test_velocity_age_confidence_and_track_id_carry_over():
    frame = load_body_model().spheres(5, [person(velocity=(0.0, 0.4, 0.0), track_id=4)])
    np.testing.assert_allclose(frame.velocities, np.tile([0.0, 0.4, 0.0], (frame.k, 1)))
    assert (frame.track_ids == 4).all() and np.allclose(frame.ages_s, 0.02) and np.allclose(frame.confidences, 0.9)
    assert frame.header.stamp_ns == 5 and frame.keypoint_names == list(KEYPOINTS)


def test_missing_head_falls_back_to_a_bigger_sphere_never_disappears():
    model = load_body_model()
    f = model.spheres(1, [person(missing=("head",))])
    i = f.names.index("head")
    assert f.priorities[i] == 0 and f.radii[i] == pytest.approx(0.16)
    np.testing.assert_allclose(f.positions[i], POSE["nose"])
    f = model.spheres(1, [person(missing=("head", "nose"))])
    i = f.names.index("head")
    assert f.radii[i] == pytest.approx(0.28)
    np.testing.assert_allclose(f.positions[i], POSE["neck"])


def test_missing_keypoints_leave_parts_out_not_nan():
    f = load_body_model().spheres(1, [person(missing=("left_elbow", "pelvis"))])
    assert not any(n.startswith(("left_upper_arm", "left_forearm", "torso")) for n in f.names)
    assert np.isfinite(f.positions).all() and np.isfinite(f.velocities).all()
    assert "left_hand_0" in f.names  # wrist and hand tip are still there


def test_two_people_share_names_with_different_track_ids():
    f = load_body_model().spheres(1, [person(track_id=0), person(track_id=5)])
    assert f.names.count("head") == 2 and f.people == 2
    assert len(f.keypoint_names) == 2 * len(KEYPOINTS) and f.keypoint_names[0] == "0:head"


@pytest.mark.parametrize(
    "data, match",
    [
        ({}, "non-empty 'parts'"),
        ({"parts": [{"name": "x", "keypoints": ["elbow"], "radius": 0.1, "priority": 1}]}, "unknown keypoint 'elbow'"),
        ({"parts": [{"name": "x", "keypoints": ["head"], "radius": -1, "priority": 1}]}, "radius"),
        ({"parts": [{"name": "x", "keypoints": ["head"], "radius": 0.1, "priority": 16}]}, "priority"),
        ({"parts": [{"name": "x", "keypoints": ["head"], "radius": 0.1, "priority": 0, "colour": 1}]}, "unknown keys"),
        ({"parts": [{"name": "x", "keypoints": ["head"], "radius": 0.1, "priority": 0}] * 2}, "unique"),
    ],
)
def test_bad_body_models_are_rejected_with_the_field(data, match):
    with pytest.raises(SourceError, match=match):
        BodyModel.from_dict(data, "test.yaml")


def test_body_model_file_errors(tmp_path):
    with pytest.raises(SourceError, match="cannot read"):
        load_body_model(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("parts: [")
    with pytest.raises(SourceError, match="not valid YAML"):
        load_body_model(bad)
