"""Time-stamped samples kept in time order, looked up at any time: the one buffer behind
tf's dynamic edges and the joint states (``JointStates``: one buffer per set of names).

A sample at a time already held is ignored, the first kept, as tf2's cache does
(TF_REPEATED_DATA): one instant has one value.

A lookup at a sample's own time is ``exact``; between two samples it is ``interpolated``
by the caller's blend, or ``bridged`` where the two lie more than ``HOLE`` times the mean
sample spacing apart (a hole in the samples: the stream stalled, and the blend is a
guess); outside the sampled span it is the end sample (``nearest``). Each lookup also
gives a gap (ns): to the farther sample when interpolated, to the nearer one when bridged
(a capture next to either end is not in the hole), to the end sample when nearest.
"""

from __future__ import annotations

import bisect
from collections.abc import Callable
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

V = TypeVar("V")
# how a value was obtained, tightest first (a lookup of several: the loosest of its parts)
METHOD_RANK = ("static", "exact", "interpolated", "bridged", "nearest")
HOLE = 3.0  # two samples this many mean spacings apart have a hole between them


class History(Generic[V]):
    """Samples sorted by time, the oldest dropped beyond ``cap``."""

    def __init__(self, cap: int = 4096) -> None:
        self.cap = cap
        self.times: list[int] = []
        self.values: list[V] = []

    def add(self, t_ns: int, value: V) -> V | None:
        """Keep ``value`` at ``t_ns``: None, or the value already held at that time (the
        new one is then ignored)."""
        i = bisect.bisect_left(self.times, t_ns)
        if i < len(self.times) and self.times[i] == t_ns:
            return self.values[i]
        self.times.insert(i, t_ns)
        self.values.insert(i, value)
        if len(self.times) > self.cap:
            del self.times[0], self.values[0]
        return None

    def at(self, t_ns: int, blend: Callable[[V, V, float], V]) -> tuple[V, str, int]:
        """The value at ``t_ns``, how it was obtained and its gap (see the module).
        ``blend(a, b, s)`` mixes the bracketing samples at fraction ``s``."""
        times = self.times
        i = bisect.bisect_left(times, t_ns)
        if i < len(times) and times[i] == t_ns:
            return self.values[i], "exact", 0
        if 0 < i < len(times):
            t0, t1 = times[i - 1], times[i]
            mixed = blend(self.values[i - 1], self.values[i], (t_ns - t0) / (t1 - t0))
            if (t1 - t0) * (len(times) - 1) > HOLE * (times[-1] - times[0]):
                return mixed, "bridged", min(t_ns - t0, t1 - t_ns)
            return mixed, "interpolated", max(t_ns - t0, t1 - t_ns)
        j = 0 if i == 0 else len(times) - 1
        return self.values[j], "nearest", abs(times[j] - t_ns)


JointSample = tuple[tuple[str, ...], NDArray[np.float64]]  # names, positions


def _lerp(a: NDArray[np.float64], b: NDArray[np.float64], s: float) -> NDArray[np.float64]:
    return a + s * (b - a)


class JointStates:
    """``sensor_msgs/JointState`` messages merged by joint name, as robot_state_publisher
    reads them: each set of names (one publisher, e.g. an arm driver; another, e.g. a lift
    or a gripper) is sampled on its own, and a lookup joins every set's value at that time.

    A set that has not published for ``STALE_NS`` while others did is not waited for: if
    it was seen once only, it is a constant (``static``, e.g. a latched publisher);
    otherwise its nearest sample says how far away it was."""

    STALE_NS = 1_000_000_000

    def __init__(self) -> None:
        self.sets: dict[tuple[str, ...], History[NDArray[np.float64]]] = {}
        self.newest = -(2**63)
        self.repeated = 0  # samples at a time their set held, with other positions: ignored

    def __bool__(self) -> bool:
        return bool(self.sets)

    def add(self, t_ns: int, names: tuple[str, ...], positions: NDArray[np.float64]) -> None:
        held = self.sets.setdefault(names, History()).add(t_ns, positions)
        if held is not None and not np.array_equal(held, positions):
            self.repeated += 1
        self.newest = max(self.newest, t_ns)

    def reached(self, t_ns: int) -> bool:
        """Whether every live set has a sample at or after ``t_ns`` (so it can be blended)."""
        return bool(self.sets) and all(
            h.times[-1] >= t_ns or self._stale(h) for h in self.sets.values()
        )

    def _stale(self, h: History[NDArray[np.float64]]) -> bool:
        return h.times[-1] < self.newest - self.STALE_NS

    def at(self, t_ns: int) -> tuple[JointSample, str, int]:
        """Every joint's position at ``t_ns``, the loosest way a set was looked up and the
        largest gap, the joints in the order their sets were first seen. A joint in several
        sets takes the value of the set nearest in time."""
        looked = []
        for names, h in self.sets.items():
            if len(h.times) == 1 and self._stale(h):
                looked.append((names, h.values[0], "static", 0))
            else:
                looked.append((names, *h.at(t_ns, _lerp)))
        by_name = dict.fromkeys((n for names in self.sets for n in names), 0.0)
        for names, q, _, _ in sorted(looked, key=lambda x: -x[3]):  # the nearest last
            by_name.update(zip(names, q.tolist(), strict=True))
        method = max((x[2] for x in looked), key=METHOD_RANK.index)
        sample = (tuple(by_name), np.array(list(by_name.values()), dtype=np.float64))
        return sample, method, max(x[3] for x in looked)
