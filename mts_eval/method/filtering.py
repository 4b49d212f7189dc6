"""The authors' per-camera moving average of p over the last W readings (W = 5).

The buffer starts full of zeros, so the first filtered value of a camera that sees p is
p / W. A missed detection (p <= 0 or NaN) leaves that camera's buffer untouched, so its
filtered value stays what it was.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray


@dataclass(frozen=True)
class MovingAverage:
    """State of the filter: ``buffer`` is (n_cameras, W), oldest reading first."""

    buffer: NDArray[np.float64]

    @classmethod
    def start(cls, n_cameras: int, window: int = 5) -> MovingAverage:
        """A fresh filter whose buffers hold W zeros."""
        return cls(np.zeros((n_cameras, window)))

    def push(self, p: ArrayLike) -> tuple[MovingAverage, NDArray[np.float64]]:
        """Add one capture's readings; returns the new state and the filtered p."""
        pa = np.asarray(p, dtype=np.float64)
        detected = np.isfinite(pa) & (pa > 0)
        shifted = np.concatenate([self.buffer[:, 1:], pa[:, None]], axis=1)
        buffer = np.where(detected[:, None], shifted, self.buffer)
        return MovingAverage(buffer), buffer.mean(axis=1)


def moving_average(p_history: ArrayLike, window: int = 5) -> NDArray[np.float64]:
    """Filter a whole (steps, n_cameras) history; returns the filtered (steps, n_cameras)."""
    hist = np.asarray(p_history, dtype=np.float64)
    state = MovingAverage.start(hist.shape[1], window)
    out = np.empty_like(hist)
    for k, row in enumerate(hist):
        state, out[k] = state.push(row)
    return out
