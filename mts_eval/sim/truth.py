"""The true gradient of p in simulation, against which the array's estimate is scored.

At a pose, the ground-truth p of the reference camera (the share of its pixels whose
nearest surface is the target: no shading, no pixel noise) is taken with the camera
displaced by +-h along each of its own axes; the central differences give grad p in the
reference-camera frame, the frame of the array's grad_f (eq. 8). Doing it at two step
sizes (5 mm and 2 mm by default) gives every step its own noise floor: the angle between
the two is what pixel quantisation and curvature alone cost.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from mts_eval.geometry import ArrayGeometry
from mts_eval.model import TrueGradient
from mts_eval.sim.render import target_share

TRUTH_H = 0.005  # metres
TRUTH_H_FINE = 0.002


def reference_pose(pose: NDArray[np.float64], geometry: ArrayGeometry) -> NDArray[np.float64]:
    """The reference camera's pose when the end effector is at ``pose``."""
    ref = pose.copy()
    ref[:3, 3] = pose[:3, 3] + pose[:3, :3] @ geometry.offsets[geometry.ref_index]
    return ref


def true_grad_p(
    scene: dict[str, Any], pose: NDArray[np.float64], geometry: ArrayGeometry, h: float
) -> NDArray[np.float64]:
    """``g_j = (p(x + h e_j) - p(x - h e_j)) / 2h`` with ``e_j`` the reference camera's
    j-th axis (central differences, O(h^2) truncation error), per metre."""
    ref = reference_pose(pose, geometry)
    width, height = geometry.image_size
    grad = np.empty(3)
    for j in range(3):
        shares = []
        for sign in (1.0, -1.0):
            moved = ref.copy()
            moved[:3, 3] += sign * h * ref[:3, j]
            shares.append(target_share(scene, moved, width, height, geometry.fov_deg))
        grad[j] = (shares[0] - shares[1]) / (2 * h)
    return grad


def true_gradient(
    scene: dict[str, Any],
    pose: NDArray[np.float64],
    geometry: ArrayGeometry,
    h: float = TRUTH_H,
    h_fine: float = TRUTH_H_FINE,
) -> TrueGradient:
    """grad p at ``pose`` at step sizes ``h`` and ``h_fine`` (see the module)."""
    return TrueGradient(
        h, true_grad_p(scene, pose, geometry, h), h_fine, true_grad_p(scene, pose, geometry, h_fine)
    )
