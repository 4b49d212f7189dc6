"""The objective f = w1 p + w2 m(q) (paper eq. 1) and manipulability (eq. 2)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def objective(p: ArrayLike, m: ArrayLike, w1: float, w2: float) -> NDArray[np.float64]:
    """Eq. 1: ``f = w1 * p + w2 * m``, elementwise (the paper asks w1 + w2 = 1).

    >>> float(objective(0.5, 0.25, 0.75, 0.25))
    0.4375
    """
    return w1 * np.asarray(p, dtype=np.float64) + w2 * np.asarray(m, dtype=np.float64)


def manipulability_indices(J: NDArray[np.float64]) -> NDArray[np.float64]:
    """Eq. 2: Yoshikawa manipulability ``m = sqrt(det(J J^T))`` of 6xN Jacobians, over
    leading batch axes: ``J`` of shape (..., 6, N) gives m of shape (...) (one stacked
    det, for the cameras of a capture). det is clipped at 0 so a singular J (det rounding
    to -1e-20) gives 0, not NaN."""
    det = np.linalg.det(J @ J.swapaxes(-1, -2))
    return np.asarray(np.sqrt(np.maximum(det, 0.0)), dtype=np.float64)


def manipulability_index(J: NDArray[np.float64]) -> float:
    """Eq. 2 of one 6xN Jacobian (``manipulability_indices``)."""
    return float(manipulability_indices(J))


def delta_area_pct(p_0: float, p_N: float) -> float:
    """dA of Table II: the change of the target's share of the reference image from the
    first view to the final one, in percentage points, ``100 (p_N - p_0)``.

    >>> delta_area_pct(0.25, 0.5)
    25.0
    """
    return 100.0 * (float(p_N) - float(p_0))
