"""Orientations (quaternions x, y, z, w) of rerun's capsules and boxes from the barrier geometry."""

from __future__ import annotations

import numpy as np


def _z_to(axis: np.ndarray) -> np.ndarray:
    """Quaternions (x, y, z, w) rotating +z onto each row of ``axis`` (rerun's capsule axis)."""
    u = axis / np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-12)
    z = np.array([0.0, 0.0, 1.0])
    cross = np.cross(np.broadcast_to(z, u.shape), u)
    w = 1.0 + u[:, 2]
    q = np.column_stack([cross, w])
    flip = w < 1e-9  # axis = -z: half a turn about x
    q[flip] = (1.0, 0.0, 0.0, 0.0)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _rows_to_quat(axes: np.ndarray) -> np.ndarray:
    """Quaternions (x, y, z, w) of rotations whose columns are the box axes (given as rows)."""
    import pinocchio as pin

    out = []
    for rows in axes:
        R = rows.T
        if np.linalg.det(R) < 0:
            R = R.copy()
            R[:, 2] *= -1  # the box is symmetric: a right-handed frame with the same faces
        q = pin.Quaternion(R)
        out.append([q.x, q.y, q.z, q.w])
    return np.array(out, dtype=float)
