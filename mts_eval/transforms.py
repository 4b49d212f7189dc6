"""Rotations and rigid transforms as pure functions: quaternions (x, y, z, w, the order of
ROS messages) to and from matrices, spherical interpolation, and 4 x 4 transforms. Used
by the tf buffer, the .mat importer, the simulator's recorder and the Rerun writer."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray


def _rows(x: float, y: float, z: float, w: float) -> list[list[float]]:
    """The rotation matrix's rows of a quaternion, normalised first (in Python floats:
    numpy scalars would make each of the few dozen operations several times slower). A
    zero quaternion gives NaN, as numpy's division by a zero norm did."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = (x / n, y / n, z / n, w / n) if n else (math.nan,) * 4
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]


def quat_to_matrix(x: float, y: float, z: float, w: float) -> NDArray[np.float64]:
    """Rotation matrix of a (normalised) quaternion."""
    return np.array(_rows(float(x), float(y), float(z), float(w)))


def matrix_to_quat(R: NDArray[np.float64]) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (Shepperd's method)."""
    tr = np.trace(R)
    if tr > 0:
        s = 2 * np.sqrt(tr + 1)
        return ((R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4)
    i = int(np.argmax(np.diag(R)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2 * np.sqrt(1 + R[i, i] - R[j, j] - R[k, k])
    q = [0.0, 0.0, 0.0, (R[k, j] - R[j, k]) / s]
    q[i], q[j], q[k] = s / 4, (R[j, i] + R[i, j]) / s, (R[k, i] + R[i, k]) / s
    return q[0], q[1], q[2], q[3]


def slerp(q0: NDArray[np.float64], q1: NDArray[np.float64], s: float) -> NDArray[np.float64]:
    """Spherical interpolation of unit quaternions (x, y, z, w)."""
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + s * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(d)
    q = (np.sin((1 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta)
    return np.asarray(q, dtype=np.float64)


def to_matrix(t: NDArray[np.float64], q: NDArray[np.float64]) -> NDArray[np.float64]:
    """The 4 x 4 homogeneous transform of translation ``t`` and quaternion ``q``."""
    r0, r1, r2 = _rows(float(q[0]), float(q[1]), float(q[2]), float(q[3]))
    tx, ty, tz = (float(v) for v in t)
    return np.array([[*r0, tx], [*r1, ty], [*r2, tz], [0.0, 0.0, 0.0, 1.0]])
