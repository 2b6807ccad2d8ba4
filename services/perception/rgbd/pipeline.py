"""The per-frame pipeline of one RGB-D camera: pose -> deproject -> track -> body-part spheres.

No threads: the ``rgbd`` source calls :meth:`RgbdPipeline.process` from its capture thread,
``hcbf bench perception`` stage by stage.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from shared.wire import DEFAULT_FRAME, BodyParts

from ..body_model import KEYPOINTS, load_body_model
from ..deproject import (
    DeprojectConfig,
    deproject_keypoints,
    drop_implausible_bones,
    measurement_covariance,
    transform_points,
)
from ..pose import BLAZEPOSE_NAMES, blazepose_to_canonical
from ..tracking import Detection, PeopleTracker, TrackingConfig
from .frame import RgbdFrame, check_frame

__all__ = ["RgbdPipeline", "StageTimes"]


@dataclass
class StageTimes:
    """Wall time of each stage of one frame, ms."""

    ms: dict[str, float] = field(default_factory=dict)

    def add(self, stage: str, t0: float) -> float:
        t1 = time.perf_counter()
        self.ms[stage] = (t1 - t0) * 1e3
        return t1


class RgbdPipeline:
    """Pose model + deprojection + tracking + body model for one camera (no threads)."""

    def __init__(self, pose_model, T_base_camera: np.ndarray, *, depth_cfg=None, tracking_cfg=None,
                 body_model=None) -> None:
        self.pose = pose_model
        self.T = np.asarray(T_base_camera, dtype=np.float64)
        self.depth_cfg = depth_cfg or DeprojectConfig()
        self.body_model = body_model or load_body_model()
        self.tracker = PeopleTracker(KEYPOINTS, tracking_cfg or TrackingConfig())
        self.landmarks = BLAZEPOSE_NAMES
        used = {"nose", "left_ear", "right_ear", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
                "left_wrist", "right_wrist", "left_pinky", "right_pinky", "left_index", "right_index", "left_hip",
                "right_hip"}
        self._used = np.array([n in used for n in BLAZEPOSE_NAMES])
        self.last_detections = 0
        self.last_valid_keypoints = 0

    def detections(self, frame: RgbdFrame, times: StageTimes | None = None):
        """Detections (base frame) of one checked frame; times the pose and deproject stages."""
        times = times or StageTimes()
        t0 = time.perf_counter()
        poses = self.pose.detect(frame.color)
        t0 = times.add("pose", t0)
        out = []
        R = self.T[:3, :3]
        for p in poses:
            conf = np.where(self._used, np.asarray(p.confidences, dtype=np.float64), 0.0)
            dep = deproject_keypoints(self.landmarks, p.uv, conf, frame.depth_m, frame.intrinsics, self.depth_cfg)
            pts_cam, kconf = blazepose_to_canonical(dep.points, dep.confidences, self.body_model.keypoints)
            drop_implausible_bones(self.body_model.keypoints, pts_cam, self.depth_cfg.max_bone_m)
            valid = np.isfinite(pts_cam).all(axis=1)
            cov = measurement_covariance(pts_cam, frame.intrinsics, self.depth_cfg)
            cov = R @ cov @ R.T
            pts = transform_points(self.T, pts_cam)
            pts[~valid] = np.nan
            out.append(Detection(pts, np.where(valid, kconf, 0.0), cov))
        times.add("deproject", t0)
        self.last_detections = len(out)
        self.last_valid_keypoints = int(sum(np.isfinite(d.points).all(axis=1).sum() for d in out))
        return out

    def process(self, frame: RgbdFrame) -> StageTimes:
        """Check, detect, deproject and track one frame (FrameError if it is unusable)."""
        times = StageTimes()
        check_frame(frame)
        dets = self.detections(frame, times)
        t0 = time.perf_counter()
        self.tracker.update(frame.stamp_ns, dets)
        times.add("tracking", t0)
        return times

    def frame(self, publish_ns: int, *, frame: str = DEFAULT_FRAME) -> BodyParts:
        """Body-part spheres predicted to ``publish_ns``, stamped with the last capture time.

        ``frame`` names the frame ``T_base_camera`` maps into (what the header says).
        """
        people = self.tracker.predict(publish_ns)
        stamp = self.tracker.last_update_ns or publish_ns
        return self.body_model.spheres(stamp, people, frame=frame)
