"""The robot side of a sample: the FR3 flange pose from the bridge's joint angles."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from shared.robot import dh

from . import CalibrationError

__all__ = ["flange_pose"]

_FR3 = None


def _fr3():
    """The FR3 kinematic model, built on first use and kept."""
    global _FR3
    if _FR3 is None:
        from shared.robot.model import RobotModel

        _FR3 = RobotModel(spheres=[])
    return _FR3


def flange_pose(q: Sequence[float], model=None) -> np.ndarray:
    """``T_base_flange`` (4x4) of the FR3 at joint angles ``q`` (the bridge's RobotState.q)."""
    model = model if model is not None else _fr3()
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (model.n,) or not np.isfinite(q).all():
        raise CalibrationError(f"q must be {model.n} finite joint angles, got {q.tolist()}")
    pin.framesForwardKinematics(model.model, model.data, q)
    return np.array(model.data.oMf[model.model.getFrameId(dh.FLANGE_FRAME)].homogeneous)
