"""Rigid displacements as 6-vectors (translation, rotation vector) and 4x4 transforms.

`move_camera_by` takes and returns camera displacements in this form: (dx, dy, dz, rx, ry, rz) in
the camera frame at the start of the motion, translation in metres, rotation vector in radians.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def exp6(delta: np.ndarray) -> np.ndarray:
    """(t, rotvec) -> 4x4 transform (translation applied in the starting frame)."""
    d = np.asarray(delta, float).reshape(6)
    t = np.eye(4)
    t[:3, :3] = Rotation.from_rotvec(d[3:]).as_matrix()
    t[:3, 3] = d[:3]
    return t


def log6(transform: np.ndarray) -> np.ndarray:
    """4x4 transform -> (t, rotvec), the inverse of `exp6`."""
    t = np.asarray(transform, float)
    return np.concatenate([t[:3, 3], Rotation.from_matrix(t[:3, :3]).as_rotvec()])


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The displacement that takes frame `a` to frame `b`, expressed in `a`: log6(a^-1 b)."""
    return log6(np.linalg.inv(a) @ b)
