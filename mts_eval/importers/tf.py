"""A small tf buffer: static and dynamic edges, chains composed, poses interpolated.

Translation is interpolated linearly and rotation by slerp between the two samples that
bracket the requested time; outside the sampled span the nearest sample is used. Every
lookup says which it did and how far (ns) the nearest sample was.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

MAX_SAMPLES = 4096  # per dynamic edge; older samples are dropped


def quat_to_matrix(x: float, y: float, z: float, w: float) -> NDArray[np.float64]:
    """Rotation matrix of a (normalised) quaternion."""
    n = np.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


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
    return (np.sin((1 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta)


def to_matrix(t: NDArray[np.float64], q: NDArray[np.float64]) -> NDArray[np.float64]:
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(*q)
    T[:3, 3] = t
    return T


@dataclass
class Lookup:
    """A looked-up transform, how it was obtained and the largest sample gap used."""

    T: NDArray[np.float64]
    method: str  # "interpolated", "nearest" or "static"
    gap_ns: int


@dataclass
class _Edge:
    parent: str
    times: list[int] = field(default_factory=list)
    values: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = field(default_factory=list)

    def add(self, t_ns: int, trans: NDArray[np.float64], quat: NDArray[np.float64]) -> None:
        i = bisect.bisect_right(self.times, t_ns)
        self.times.insert(i, t_ns)
        self.values.insert(i, (trans, quat))
        if len(self.times) > MAX_SAMPLES:
            del self.times[0], self.values[0]

    def at(self, t_ns: int) -> Lookup:
        i = bisect.bisect_left(self.times, t_ns)
        if i < len(self.times) and self.times[i] == t_ns:
            return Lookup(to_matrix(*self.values[i]), "interpolated", 0)
        if 0 < i < len(self.times):
            t0, t1 = self.times[i - 1], self.times[i]
            s = (t_ns - t0) / (t1 - t0)
            (a, qa), (b, qb) = self.values[i - 1], self.values[i]
            return Lookup(
                to_matrix(a + s * (b - a), slerp(qa, qb, s)),
                "interpolated",
                max(t_ns - t0, t1 - t_ns),
            )
        j = 0 if i == 0 else len(self.times) - 1
        return Lookup(to_matrix(*self.values[j]), "nearest", abs(self.times[j] - t_ns))


def _frame(name: str) -> str:
    return name.lstrip("/")


class TfBuffer:
    """Edges parent -> child from /tf (dynamic) and /tf_static (static)."""

    def __init__(self) -> None:
        self.static: dict[str, tuple[str, NDArray[np.float64]]] = {}
        self.dynamic: dict[str, _Edge] = {}

    def add_transform(
        self, parent: str, child: str, t_ns: int, trans: Any, rot: Any, static: bool
    ) -> None:
        tr = np.array([trans.x, trans.y, trans.z], dtype=np.float64)
        q = np.array([rot.x, rot.y, rot.z, rot.w], dtype=np.float64)
        parent, child = _frame(parent), _frame(child)
        if static:
            self.static[child] = (parent, to_matrix(tr, q))
        else:
            self.dynamic.setdefault(child, _Edge(parent)).add(t_ns, tr, q)

    def add_message(self, msg: Any, static: bool) -> None:
        """A tf2_msgs/TFMessage (or the legacy tf/tfMessage)."""
        for ts in msg.transforms:
            stamp = ts.header.stamp.sec * 1_000_000_000 + ts.header.stamp.nanosec
            self.add_transform(
                ts.header.frame_id,
                ts.child_frame_id,
                stamp,
                ts.transform.translation,
                ts.transform.rotation,
                static,
            )

    def chain(self, parent: str, child: str) -> list[str] | None:
        """Frames from child up to parent, or None if they are not connected."""
        frames, f = [child], child
        while f != parent:
            if f in self.dynamic:
                f = self.dynamic[f].parent
            elif f in self.static:
                f = self.static[f][0]
            else:
                return None
            if f in frames:
                return None
            frames.append(f)
        return frames

    def latest_ns(self, parent: str, child: str) -> int | None:
        """The latest time all dynamic edges of the chain have reached (None: no chain)."""
        frames = self.chain(_frame(parent), _frame(child))
        if frames is None:
            return None
        ends = [self.dynamic[f].times[-1] for f in frames[:-1] if f in self.dynamic]
        return min(ends) if ends else 2**63 - 1

    def lookup(self, parent: str, child: str, t_ns: int) -> Lookup | None:
        """T_parent_child at t_ns, composed along the chain; None if not connected."""
        frames = self.chain(_frame(parent), _frame(child))
        if frames is None:
            return None
        T, method, gap = np.eye(4), "static", 0
        for f in frames[:-1]:
            if f in self.dynamic:
                lk = self.dynamic[f].at(t_ns)
                T = lk.T @ T
                gap = max(gap, lk.gap_ns)
                method = "nearest" if "nearest" in (method, lk.method) else lk.method
            else:
                T = self.static[f][1] @ T
        return Lookup(T, method, gap)
