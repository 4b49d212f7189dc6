"""Roll/pitch that centre the target in the reference image (paper section III-B).

``dRoll = rad(FOV_x (c_x - W/2) / W)``, ``dPitch = rad(FOV_y (c_y - H/2) / H)``; an angle
whose magnitude is below the dead band is zeroed; yaw is ignored.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray


def centring_angles(
    centroid: tuple[float, float] | None,
    image_size: tuple[int, int],
    fov_deg: tuple[float, float],
    dead_band: float = 0.0,
) -> tuple[float, float]:
    """(d_roll, d_pitch) in radians; (0, 0) when the target was not found.

    >>> centring_angles((168.0, 112.0), (224, 224), (60.0, 60.0))
    (0.2617993877991494, 0.0)
    """
    if centroid is None:
        return 0.0, 0.0
    (c_x, c_y), (w, h) = centroid, image_size
    d_roll = math.radians(fov_deg[0] * (c_x - w / 2) / w)
    d_pitch = math.radians(fov_deg[1] * (c_y - h / 2) / h)
    return (
        0.0 if abs(d_roll) < dead_band else d_roll,
        0.0 if abs(d_pitch) < dead_band else d_pitch,
    )


def centring_angles_all(
    centroids: NDArray[np.float64],
    image_size: tuple[int, int] | NDArray[np.float64],
    fov_deg: tuple[float, float],
    dead_band: float = 0.0,
) -> NDArray[np.float64]:
    """``centring_angles`` of every row of an (N, 2) centroid array (NaN = not found),
    as an (N, 2) array of (d_roll, d_pitch); ``image_size`` is one (w, h) or one per
    row (N, 2)."""
    c = np.asarray(centroids, dtype=np.float64).reshape(-1, 2)
    size = np.array(image_size, dtype=np.float64)
    angles = np.radians(np.array(fov_deg, dtype=np.float64) * (c - size / 2) / size)
    angles[np.isnan(angles) | (np.abs(angles) < dead_band)] = 0.0
    return angles
