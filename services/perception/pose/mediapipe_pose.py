"""MediaPipe BlazePose (legacy ``mp.solutions.pose``) as a :class:`~.PoseModel`.

Only ``model_complexity=1`` is used: its ``pose_landmark_full.tflite`` ships in the wheel
(0 and 2 would be downloaded at run time, which this project never does). Video mode
(``static_image_mode=False``) runs the person detector only when tracking is lost, which is
what makes ~30 ms per 640x480 frame on two CPU cores; MediaPipe's own landmark smoothing is
off by default because the Kalman tracker downstream does the filtering (and models the lag).
One person per image (a BlazePose limitation).
"""

from __future__ import annotations

import numpy as np

from . import BLAZEPOSE_NAMES, POSE_EXTRA_HINT, Pose2D, PoseModel, PoseModelUnavailable

__all__ = ["MediaPipePose"]


def _import_mediapipe():
    try:
        import mediapipe as mp  # noqa: PLC0415 - optional dependency
        from mediapipe.python.solutions import pose as mp_pose  # noqa: PLC0415
    except ImportError as exc:
        raise PoseModelUnavailable(f"the pose model needs MediaPipe, which is not installed ({exc}); {POSE_EXTRA_HINT}") from exc
    return mp, mp_pose


class MediaPipePose(PoseModel):
    name = "mediapipe"
    names = BLAZEPOSE_NAMES

    def __init__(
        self,
        static_image_mode: bool = False,
        min_detection_confidence: float = 0.5,
        min_tracking_confidence: float = 0.5,
        smooth_landmarks: bool = False,
    ) -> None:
        mp, mp_pose = _import_mediapipe()
        self.version = getattr(mp, "__version__", "?")
        self._pose = mp_pose.Pose(
            static_image_mode=static_image_mode,
            model_complexity=1,
            smooth_landmarks=smooth_landmarks,
            enable_segmentation=False,
            min_detection_confidence=min_detection_confidence,
            min_tracking_confidence=min_tracking_confidence,
        )

    def detect(self, rgb: np.ndarray) -> list[Pose2D]:
        img = np.asarray(rgb)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8 or img.size == 0:
            raise ValueError(f"pose model needs an RGB uint8 image (H, W, 3), got {img.dtype} {img.shape}")
        h, w = img.shape[:2]
        result = self._pose.process(np.ascontiguousarray(img))
        if result.pose_landmarks is None:
            return []
        lms = result.pose_landmarks.landmark
        uv = np.array([[lm.x * w, lm.y * h] for lm in lms], dtype=np.float64)
        conf = np.array([lm.visibility for lm in lms], dtype=np.float64)
        conf = np.clip(np.nan_to_num(conf, nan=0.0), 0.0, 1.0)
        return [Pose2D(BLAZEPOSE_NAMES, uv, conf)]

    def close(self) -> None:
        pose, self._pose = getattr(self, "_pose", None), None
        if pose is not None:
            pose.close()
