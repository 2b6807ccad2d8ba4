"""Kalman keypoint tracking: noise, dropouts, gating, ageing out, several people, latency."""

from __future__ import annotations

import numpy as np
import pytest

from services.perception.tracking import Detection, PeopleTracker, TrackingConfig

T0 = 1_700_000_000_000_000_000
DT_NS = 33_333_333  # 30 Hz
NAMES = ["head", "left_wrist", "right_wrist"]


def det(points, conf=0.9, source_id=None):
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return Detection(pts, np.full(len(pts), conf), None, source_id)


def trajectory(t):
    """Head still, left wrist at 0.5 m/s along y, right wrist on a circle (|v| = 0.6 m/s)."""
    w = 2.0
    return np.array([
        [1.0, 0.0, 1.6],
        [0.8, -0.3 + 0.5 * t, 1.1],
        [0.7 + 0.3 * np.cos(w * t), 0.3 + 0.3 * np.sin(w * t), 1.0],
    ]), np.array([[0, 0, 0], [0, 0.5, 0], [-0.6 * np.sin(w * t), 0.6 * np.cos(w * t), 0]])


def test_velocity_from_noisy_positions_is_bounded():
    rng = np.random.default_rng(0)
    trk = PeopleTracker(NAMES, TrackingConfig(meas_noise_m=0.01))
    errs = []
    for i in range(150):
        t = i * DT_NS / 1e9
        p, v = trajectory(t)
        trk.update(T0 + i * DT_NS, [det(p + rng.normal(0, 0.01, p.shape))])
        if i >= 30:
            est = trk.predict(T0 + i * DT_NS)[0]
            errs.append(np.linalg.norm(est.velocities - v, axis=1))
            assert np.linalg.norm(est.positions - p, axis=1).max() < 0.05
    errs = np.array(errs)
    assert np.sqrt(np.mean(errs**2, axis=0)).max() < 0.2  # m/s rms, with 1 cm noise at 30 Hz
    assert errs.max() < 0.6


def test_dropouts_predict_grow_uncertainty_publish_the_age_and_age_out():
    cfg = TrackingConfig(meas_noise_m=0.005, max_age_s=0.5)
    trk = PeopleTracker(NAMES, cfg)
    for i in range(60):
        p, _ = trajectory(i * DT_NS / 1e9)
        trk.update(T0 + i * DT_NS, [det(p)])
    last = T0 + 59 * DT_NS
    std_before = trk.position_std(last)[0]
    # the left wrist disappears for 6 frames (0.2 s); the others stay measured
    for j in range(1, 7):
        p, _ = trajectory((59 + j) * DT_NS / 1e9)
        p[1] = np.nan
        trk.update(last + j * DT_NS, [det(p)])
    est = trk.predict(last + 6 * DT_NS)[0]
    assert est.valid.all()
    assert est.ages_s[1] == pytest.approx(6 * DT_NS / 1e9, abs=1e-6) and est.ages_s[0] == 0.0
    p_true, _ = trajectory((59 + 6) * DT_NS / 1e9)
    assert np.linalg.norm(est.positions[1] - p_true[1]) < 0.02  # predicted along at 0.5 m/s
    std_after = trk.position_std(last + 6 * DT_NS)[0]
    assert std_after[1] > 3 * std_before[1] and std_after[0] < 1.5 * std_before[0]
    assert est.confidences[1] < est.confidences[0]
    # past max_age_s the wrist is no longer reported, the person still is
    (est,) = trk.predict(last + int(0.6e9))  # the others are younger (measured 0.2 s later)
    assert not est.valid[1] and est.valid[0] and np.isnan(est.positions[1]).all()
    # nobody measured for longer than max_age_s: the track is deleted
    trk.update(last + int(0.7e9), [])
    assert trk.predict(last + int(0.7e9)) == []
    assert trk.tracks == {}


@pytest.mark.parametrize("source_id", [None, 2])
def test_gating_rejects_an_outlier_and_restarts_after_repeated_rejections(source_id):
    trk = PeopleTracker(NAMES, TrackingConfig(meas_noise_m=0.01, max_rejects=3))
    p, _ = trajectory(0.0)
    for i in range(30):
        trk.update(T0 + i * DT_NS, [det(p, source_id=source_id)])
    bad = p.copy()
    bad[1, 0] += 2.0  # the left wrist deprojected onto the wall, 2 m behind
    trk.update(T0 + 30 * DT_NS, [det(bad, source_id=source_id)])
    (est,) = trk.predict(T0 + 30 * DT_NS)
    assert est.positions[1, 0] == pytest.approx(p[1, 0], abs=0.01) and trk.rejected == 1
    for i in range(31, 33):
        trk.update(T0 + i * DT_NS, [det(bad, source_id=source_id)])
    (est,) = trk.predict(T0 + 32 * DT_NS)
    assert est.positions[1, 0] == pytest.approx(bad[1, 0])  # re-initialised: it really is there
    assert len(trk.tracks) == 1


def test_a_detection_far_from_every_track_starts_a_new_one():
    trk = PeopleTracker(["head"], TrackingConfig())
    trk.update(T0, [det([[1.0, 0.0, 1.6]])])
    trk.update(T0 + DT_NS, [det([[3.0, 0.0, 1.6]])])
    assert sorted(trk.tracks) == [0, 1]


def test_latency_compensation_extrapolates_to_the_publish_time():
    trk = PeopleTracker(["left_wrist"], TrackingConfig(meas_noise_m=0.002))
    for i in range(60):
        t = i * DT_NS / 1e9
        trk.update(T0 + i * DT_NS, [det([[0.5, 1.0 * t, 1.0]])])  # 1 m/s along y
    est = trk.predict(T0 + 59 * DT_NS + 50_000_000)[0]  # published 50 ms after capture
    assert est.positions[0, 1] == pytest.approx(59 * DT_NS / 1e9 + 0.05, abs=0.005)
    assert est.velocities[0, 1] == pytest.approx(1.0, abs=0.05)
    assert est.ages_s[0] == pytest.approx(0.05)


def test_several_anonymous_people_keep_their_ids():
    trk = PeopleTracker(["head"], TrackingConfig())
    for i in range(40):
        a = [[1.0, -0.5 + 0.01 * i, 1.6]]
        b = [[1.0, 0.8 - 0.01 * i, 1.7]]
        dets = [det(b), det(a)] if i % 2 else [det(a), det(b)]  # order changes every frame
        trk.update(T0 + i * DT_NS, dets)
    people = trk.predict(T0 + 39 * DT_NS)
    assert len(people) == 2
    by_id = {p.track_id: p.positions[0, 1] for p in people}
    assert by_id[0] == pytest.approx(-0.5 + 0.39, abs=0.02)  # the first seen is track 0
    assert by_id[1] == pytest.approx(0.8 - 0.39, abs=0.02)


def test_source_ids_are_kept_as_track_ids():
    trk = PeopleTracker(["head"], TrackingConfig())
    trk.update(T0, [det([[1, 0, 1.6]], source_id=7), det([[2, 0, 1.6]], source_id=3)])
    trk.update(T0 + DT_NS, [det([[2, 0, 1.6]], source_id=3), det([[1.5, 1, 1]])])
    ids = sorted(p.track_id for p in trk.predict(T0 + DT_NS))
    assert ids[:2] == [0, 3] or 7 in ids
    assert {3, 7} <= set(ids)


def test_never_a_non_finite_output_and_out_of_order_frames_are_dropped():
    trk = PeopleTracker(NAMES, TrackingConfig())
    trk.update(T0, [det([[np.nan] * 3, [np.inf, 0, 0], [0.5, 0.5, 1.0]])])
    out = trk.predict(T0 + DT_NS)
    assert len(out) == 1 and out[0].valid.tolist() == [False, False, True]
    trk.update(T0 - DT_NS, [det([[9.0, 9.0, 9.0]] * 3)])  # older than the last frame: ignored
    out = trk.predict(T0 + DT_NS)[0]
    assert np.isfinite(out.positions[out.valid]).all() and out.valid.sum() == 1


def test_config_validation():
    with pytest.raises(ValueError, match="accel_noise"):
        TrackingConfig(accel_noise=0).validate()
    with pytest.raises(ValueError, match="max_rejects"):
        TrackingConfig(max_rejects=0).validate()
