"""Time-stamped samples kept in time order, looked up at any time: the one buffer behind
tf's dynamic edges and the joint states.

A lookup at a sample's own time is ``exact``; between two samples it is ``interpolated``
by the caller's blend (or, where the two cannot be blended, the nearer sample:
``nearest``); outside the sampled span it is the end sample (``nearest``). Each lookup also
gives the largest gap (ns) to the samples it used.
"""

from __future__ import annotations

import bisect
from collections.abc import Callable
from typing import Generic, TypeVar

V = TypeVar("V")


class History(Generic[V]):
    """Samples sorted by time, the oldest dropped beyond ``cap``."""

    def __init__(self, cap: int = 4096) -> None:
        self.cap = cap
        self.times: list[int] = []
        self.values: list[V] = []

    def add(self, t_ns: int, value: V) -> None:
        i = bisect.bisect_right(self.times, t_ns)
        self.times.insert(i, t_ns)
        self.values.insert(i, value)
        if len(self.times) > self.cap:
            del self.times[0], self.values[0]

    def at(self, t_ns: int, blend: Callable[[V, V, float], V | None]) -> tuple[V, str, int]:
        """The value at ``t_ns``, how it was obtained, and the gap to the samples used.
        ``blend(a, b, s)`` mixes the bracketing samples at fraction ``s`` (None: they
        cannot be mixed)."""
        i = bisect.bisect_left(self.times, t_ns)
        if i < len(self.times) and self.times[i] == t_ns:
            return self.values[i], "exact", 0
        if 0 < i < len(self.times):
            t0, t1 = self.times[i - 1], self.times[i]
            mixed = blend(self.values[i - 1], self.values[i], (t_ns - t0) / (t1 - t0))
            if mixed is not None:
                return mixed, "interpolated", max(t_ns - t0, t1 - t_ns)
            j = i - 1 if t_ns - t0 < t1 - t_ns else i
        else:
            j = 0 if i == 0 else len(self.times) - 1
        return self.values[j], "nearest", abs(self.times[j] - t_ns)
