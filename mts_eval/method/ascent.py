"""One gradient-ascent step on the end-effector translation (paper eq. 9)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def ascent_step(x_k: ArrayLike, grad_f: ArrayLike, alpha: float) -> NDArray[np.float64]:
    """Eq. 9: ``x_{k+1} = x_k + alpha * grad_f`` (translation only, same frame as grad_f).

    >>> ascent_step([0.0, 0.0, 0.0], [1.0, 0.0, 2.0], 0.001).tolist()
    [0.001, 0.0, 0.002]
    """
    return np.asarray(x_k, dtype=np.float64) + alpha * np.asarray(grad_f, dtype=np.float64)
