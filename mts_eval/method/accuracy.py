"""How far one gradient is from another: the angle and the length ratio, row by row.

Used to score the array's estimate against the true gradient (simulation) or against
what the controller logged; pure numpy, batch axes first.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def angle_deg(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Angle in degrees between the last-axis 3-vectors of ``a`` and ``b``; NaN where
    either is zero or NaN.

    >>> float(angle_deg([1.0, 0.0, 0.0], [0.0, 2.0, 0.0]))
    90.0
    """
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    zero = (np.linalg.norm(x, axis=-1) == 0) | (np.linalg.norm(y, axis=-1) == 0)
    # atan2(|a x b|, a . b): accurate for small angles, where arccos of the cosine is not
    angle = np.degrees(np.arctan2(np.linalg.norm(np.cross(x, y), axis=-1), np.sum(x * y, axis=-1)))
    return np.where(zero, np.nan, angle)


def length_ratio(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """``|a| / |b|`` over the last axis; NaN where ``|b|`` is 0.

    >>> float(length_ratio([3.0, 4.0, 0.0], [0.0, 0.0, 10.0]))
    0.5
    """
    na = np.linalg.norm(np.asarray(a, dtype=np.float64), axis=-1)
    nb = np.linalg.norm(np.asarray(b, dtype=np.float64), axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(nb > 0, na / np.where(nb > 0, nb, 1.0), np.nan)
