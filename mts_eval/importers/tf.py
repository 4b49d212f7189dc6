"""A small tf buffer: static and dynamic edges, chains composed, poses interpolated.

Translation is interpolated linearly and rotation by slerp between the two samples that
bracket the requested time (``history.History``); at a sample's own time the sample is
used as it is; outside the sampled span the nearest sample is used. Every lookup says which
it did and how far (ns) the nearest sample was.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mts_eval.importers.history import History

MAX_SAMPLES = 4096  # per dynamic edge; older samples are dropped
# how a chain's transform was obtained: the loosest of its edges' ways
METHOD_RANK = ("static", "exact", "interpolated", "nearest")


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
    method: str  # "exact", "interpolated", "nearest" or "static"
    gap_ns: int


Sample = tuple[NDArray[np.float64], NDArray[np.float64]]  # translation, quaternion


def _blend(a: Sample, b: Sample, s: float) -> Sample:
    """Translation linearly, rotation by slerp, at fraction ``s`` from ``a`` to ``b``."""
    return a[0] + s * (b[0] - a[0]), slerp(a[1], b[1], s)


class _Edge:
    """A dynamic edge: its parent frame and the sampled transforms."""

    def __init__(self, parent: str) -> None:
        self.parent = parent
        self.samples: History[Sample] = History(MAX_SAMPLES)

    def add(self, t_ns: int, trans: NDArray[np.float64], quat: NDArray[np.float64]) -> None:
        self.samples.add(t_ns, (trans, quat))

    def at(self, t_ns: int) -> Lookup:
        (trans, quat), method, gap = self.samples.at(t_ns, _blend)
        return Lookup(to_matrix(trans, quat), method, gap)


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
        ends = [self.dynamic[f].samples.times[-1] for f in frames[:-1] if f in self.dynamic]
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
                method = max(method, lk.method, key=METHOD_RANK.index)  # the loosest
            else:
                T = self.static[f][1] @ T
        return Lookup(T, method, gap)
