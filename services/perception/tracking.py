"""Keypoint tracking: a constant-velocity Kalman filter per keypoint, for several people.

Each tracked person has the same ``K`` named keypoints (the source's skeleton mapped to the
canonical names of ``services.perception.body_model``). Per keypoint the state is
``x = [p, v]`` (base frame, m and m/s) with the white-noise-acceleration model::

    F = [[I, dt I], [0, I]]      Q = q * [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]]

(``q = accel_noise^2``, m^2/s^3) and a position measurement ``z = p + w``, ``w ~ N(0, R)``
(``R`` from the source: anisotropic for a depth camera, bigger along the viewing ray).

* **gating**: a measurement whose squared Mahalanobis distance ``y^T S^-1 y`` exceeds
  ``gate_chi2`` (chi-square, 3 dof; 16.3 = 99.9 %) is rejected as an outlier (a hand
  deprojected onto the wall); after ``max_rejects`` rejections in a row the keypoint is
  re-initialised at the measurement (the person really moved while unseen).
* **dropouts**: a keypoint without a measurement is predicted; its covariance grows with
  ``Q`` and its ``age`` (time since the last accepted measurement) is published; older
  than ``max_age_s`` it is no longer reported, and a person none of whose keypoints is
  younger than ``max_age_s`` is deleted.
* **latency compensation**: :meth:`PeopleTracker.predict` extrapolates every keypoint to a
  given time (the publish time), so the published positions are where the person is *now*
  and not where the camera saw them one pipeline latency ago.
* **several people**: detections that carry the source's own id (ZED body tracking) keep
  that id as the track id; anonymous detections (single-person pose model) are associated
  greedily with the predicted tracks by the median keypoint distance, within
  ``associate_m``; a detection left over starts a new track with a fresh id.

Confidence published per keypoint: the last measured confidence, decaying linearly to 0 at
``max_age_s``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from shared.config_fields import bounded, check_bounds

__all__ = ["Detection", "KeypointTrack", "PeopleTracker", "TrackedPerson", "TrackingConfig"]


@dataclass
class TrackingConfig:
    """Kalman filter and track management (``tracking`` section of the perception config)."""

    #: Acceleration std of the motion model, m/s^2 (q = accel_noise^2): how fast the filter
    #: follows a change of velocity against how much measurement noise reaches the velocity.
    accel_noise: float = bounded(3.0, gt=0.0, unit="m/s^2")
    #: Measurement std used when a detection carries no covariance, m.
    meas_noise_m: float = bounded(0.02, gt=0.0, unit="m")
    #: Velocity std of a new keypoint, m/s (the approach speed of ISO 13855 is 1.6-2 m/s).
    init_velocity_std: float = bounded(1.0, gt=0.0, unit="m/s")
    #: Squared-Mahalanobis gate (chi-square, 3 dof): 16.27 = 99.9 %.
    gate_chi2: float = bounded(16.27, gt=0.0)
    #: Rejections in a row after which a keypoint restarts at the measurement.
    max_rejects: int = bounded(3, ge=1, le=1000)
    #: A keypoint not measured for longer than this is not reported; a person whose keypoints
    #: are all older is deleted, s.
    max_age_s: float = bounded(0.5, gt=0.0, unit="s")
    #: Anonymous detections join the nearest predicted track within this median distance, m.
    associate_m: float = bounded(0.5, gt=0.0, unit="m")
    #: Never extrapolate further than this ahead of the last measurement, s.
    max_predict_s: float = bounded(0.5, gt=0.0, unit="s")

    def validate(self) -> None:
        check_bounds(self)  # also when built without the config loader


@dataclass
class Detection:
    """One person in one frame: ``points`` (K, 3) base frame, NaN rows = not measured."""

    points: np.ndarray
    confidences: np.ndarray  # (K,) in [0, 1]
    covariances: np.ndarray | None = None  # (K, 3, 3), base frame; None: meas_noise_m
    source_id: int | None = None  # the source's own track id (ZED), kept as the track id


@dataclass
class TrackedPerson:
    """Keypoints of one person predicted to one time (see :meth:`PeopleTracker.predict`)."""

    track_id: int
    positions: np.ndarray  # (K, 3)
    velocities: np.ndarray  # (K, 3)
    ages_s: np.ndarray  # (K,) since the last accepted measurement
    confidences: np.ndarray  # (K,)
    valid: np.ndarray  # (K,) bool: initialised and younger than max_age_s

    def point(self, i: int) -> np.ndarray | None:
        return self.positions[i] if self.valid[i] else None


def _cv_matrices(dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """Constant velocity with a piecewise-constant white acceleration of variance ``q``."""
    I3 = np.eye(3)
    F = np.block([[I3, dt * I3], [np.zeros((3, 3)), I3]])
    Q = q * np.block([[dt**4 / 4 * I3, dt**3 / 2 * I3], [dt**3 / 2 * I3, dt**2 * I3]])
    return F, Q


class KeypointTrack:
    """The Kalman filters of the K keypoints of one person (vectorised over keypoints)."""

    def __init__(self, track_id: int, k: int, cfg: TrackingConfig) -> None:
        self.track_id = track_id
        self.k = k
        self.cfg = cfg
        self.x = np.zeros((k, 6))
        self.P = np.tile(np.eye(6), (k, 1, 1))
        self.initialised = np.zeros(k, dtype=bool)
        self.t = np.zeros(k)  # time of the filter state, s
        self.t_meas = np.full(k, -np.inf)  # last accepted measurement, s
        self.conf = np.zeros(k)
        self.rejects = np.zeros(k, dtype=np.int64)
        self.rejected_total = 0
        self.updates = 0

    # -- filter ----------------------------------------------------------------------
    def _predict_to(self, i: int, t: float) -> None:
        dt = t - self.t[i]
        if dt <= 0:
            return
        F, Q = _cv_matrices(dt, self.cfg.accel_noise**2)
        self.x[i] = F @ self.x[i]
        self.P[i] = F @ self.P[i] @ F.T + Q
        self.t[i] = t

    def _init(self, i: int, t: float, z: np.ndarray, R: np.ndarray, conf: float) -> None:
        self.x[i] = np.concatenate([z, np.zeros(3)])
        self.P[i] = np.zeros((6, 6))
        self.P[i][:3, :3] = R
        self.P[i][3:, 3:] = np.eye(3) * self.cfg.init_velocity_std**2
        self.t[i] = t
        self.t_meas[i] = t
        self.conf[i] = conf
        self.initialised[i] = True
        self.rejects[i] = 0

    def update(self, t: float, det: Detection) -> None:
        pts = np.asarray(det.points, dtype=np.float64).reshape(self.k, 3)
        confs = np.asarray(det.confidences, dtype=np.float64).reshape(self.k)
        sigma2 = self.cfg.meas_noise_m**2
        for i in range(self.k):
            z = pts[i]
            if not np.isfinite(z).all():
                continue
            R = det.covariances[i] if det.covariances is not None else np.eye(3) * sigma2
            if not np.isfinite(R).all():
                R = np.eye(3) * sigma2
            conf = float(confs[i]) if math.isfinite(confs[i]) else 0.0
            stale = not self.initialised[i] or t - self.t_meas[i] > self.cfg.max_age_s
            if stale:
                self._init(i, t, z, R, conf)
                continue
            if t < self.t[i]:  # out-of-order measurement: ignore (never rewind a filter)
                continue
            self._predict_to(i, t)
            y = z - self.x[i][:3]
            S = self.P[i][:3, :3] + R
            try:
                Sinv = np.linalg.inv(S)
            except np.linalg.LinAlgError:
                continue
            d2 = float(y @ Sinv @ y)
            if not math.isfinite(d2) or d2 > self.cfg.gate_chi2:
                self.rejects[i] += 1
                self.rejected_total += 1
                if self.rejects[i] >= self.cfg.max_rejects:
                    self._init(i, t, z, R, conf)
                continue
            Kg = self.P[i][:, :3] @ Sinv  # (6, 3)
            self.x[i] = self.x[i] + Kg @ y
            IKH = np.eye(6)
            IKH[:, :3] -= Kg
            # Joseph form: stays symmetric positive definite under rounding.
            self.P[i] = IKH @ self.P[i] @ IKH.T + Kg @ R @ Kg.T
            self.t_meas[i] = t
            self.conf[i] = conf
            self.rejects[i] = 0
        self.updates += 1

    # -- output ----------------------------------------------------------------------
    def predict(self, t: float) -> TrackedPerson:
        """Every keypoint extrapolated to ``t`` (the state itself is not changed)."""
        cfg = self.cfg
        age = np.where(self.initialised, t - self.t_meas, np.inf)
        valid = self.initialised & (age <= cfg.max_age_s)
        horizon = np.clip(t - self.t, 0.0, cfg.max_predict_s)
        pos = self.x[:, :3] + self.x[:, 3:] * horizon[:, None]
        vel = self.x[:, 3:].copy()
        finite = np.isfinite(pos).all(axis=1) & np.isfinite(vel).all(axis=1)
        valid &= finite
        pos[~valid] = np.nan
        vel[~valid] = np.nan
        ages = np.where(valid, np.maximum(age, 0.0), 0.0)
        conf = np.where(valid, self.conf * np.clip(1.0 - ages / cfg.max_age_s, 0.0, 1.0), 0.0)
        return TrackedPerson(self.track_id, pos, vel, ages, conf, valid)

    def alive(self, t: float) -> bool:
        return bool(np.any(self.initialised & (t - self.t_meas <= self.cfg.max_age_s)))

    def position_std(self, t: float | None = None) -> np.ndarray:
        """(K,) RMS position standard deviation of each keypoint, predicted to ``t`` (s), m."""
        P = self.P[:, :3, :3].copy()
        if t is not None:
            for i in range(self.k):
                dt = t - self.t[i]
                if dt > 0:
                    F, Q = _cv_matrices(dt, self.cfg.accel_noise**2)
                    P[i] = (F @ self.P[i] @ F.T + Q)[:3, :3]
        return np.sqrt(np.trace(P, axis1=1, axis2=2) / 3.0)


@dataclass
class PeopleTracker:
    """Tracks of several people; :meth:`update` once per frame, :meth:`predict` to publish."""

    names: Sequence[str]
    cfg: TrackingConfig = field(default_factory=TrackingConfig)

    def __post_init__(self) -> None:
        self.names = list(self.names)
        self.k = len(self.names)
        self.tracks: dict[int, KeypointTrack] = {}
        self._next_id = 0
        self._by_source: dict[int, int] = {}
        self.t0_ns: int | None = None
        self.last_update_ns: int | None = None
        self.frames = 0

    def _t(self, stamp_ns: int) -> float:
        if self.t0_ns is None:
            self.t0_ns = int(stamp_ns)
        return (int(stamp_ns) - self.t0_ns) / 1e9

    def _new_track(self, track_id: int | None = None) -> KeypointTrack:
        if track_id is None:
            while self._next_id in self.tracks or self._next_id in self._by_source.values():
                self._next_id += 1
            track_id = self._next_id
            self._next_id += 1
        trk = KeypointTrack(track_id, self.k, self.cfg)
        self.tracks[track_id] = trk
        return trk

    def update(self, stamp_ns: int, detections: Sequence[Detection]) -> None:
        """Fuse the detections of one frame captured at ``stamp_ns`` (wall clock, ns)."""
        t = self._t(stamp_ns)
        if self.last_update_ns is not None and stamp_ns < self.last_update_ns:
            return  # out of order: a frame older than the last one is dropped
        self.last_update_ns = int(stamp_ns)
        self.frames += 1
        anonymous: list[Detection] = []
        for det in detections:
            if det.source_id is not None and det.source_id >= 0:
                tid = int(det.source_id)
                trk = self.tracks.get(tid) or self._new_track(tid)
                self._by_source[tid] = tid
                trk.update(t, det)
            else:
                anonymous.append(det)
        if anonymous:
            self._associate(t, anonymous)
        for tid in [tid for tid, trk in self.tracks.items() if not trk.alive(t)]:
            del self.tracks[tid]
            self._by_source.pop(tid, None)

    def _associate(self, t: float, dets: list[Detection]) -> None:
        taken_ids = {tid for tid in self._by_source}
        candidates = [trk for tid, trk in self.tracks.items() if tid not in taken_ids]
        pairs = []
        for di, det in enumerate(dets):
            pts = np.asarray(det.points, dtype=np.float64).reshape(self.k, 3)
            for trk in candidates:
                pred = trk.predict(t)
                both = pred.valid & np.isfinite(pts).all(axis=1)
                if not both.any():
                    continue
                cost = float(np.median(np.linalg.norm(pts[both] - pred.positions[both], axis=1)))
                if cost <= self.cfg.associate_m:
                    pairs.append((cost, di, trk.track_id))
        pairs.sort()
        used_d: set[int] = set()
        used_t: set[int] = set()
        for _, di, tid in pairs:
            if di in used_d or tid in used_t:
                continue
            self.tracks[tid].update(t, dets[di])
            used_d.add(di)
            used_t.add(tid)
        for di, det in enumerate(dets):
            if di not in used_d and np.isfinite(np.asarray(det.points, dtype=np.float64)).all(axis=1).any():
                self._new_track().update(t, det)

    def predict(self, stamp_ns: int) -> list[TrackedPerson]:
        """Every live person predicted to ``stamp_ns`` (wall clock, ns), by track id."""
        if self.t0_ns is None:
            return []
        t = self._t(stamp_ns)
        out = []
        for tid in sorted(self.tracks):
            person = self.tracks[tid].predict(t)
            if person.valid.any():
                out.append(person)
        return out

    def position_std(self, stamp_ns: int) -> dict[int, np.ndarray]:
        """Per track id: (K,) position std of each keypoint predicted to ``stamp_ns``, m."""
        if self.t0_ns is None:
            return {}
        t = self._t(stamp_ns)
        return {tid: trk.position_std(t) for tid, trk in self.tracks.items()}

    @property
    def rejected(self) -> int:
        return sum(trk.rejected_total for trk in self.tracks.values())
