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

from mts_eval.errors import MtsError
from mts_eval.importers.history import METHOD_RANK, History
from mts_eval.transforms import slerp, to_matrix

MAX_SAMPLES = 4096  # per dynamic edge; older samples are dropped


@dataclass
class Lookup:
    """A looked-up transform, how it was obtained and the largest sample gap used."""

    T: NDArray[np.float64]
    method: str  # "static", "exact", "interpolated", "bridged" or "nearest" (METHOD_RANK)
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

    def add(self, t_ns: int, trans: NDArray[np.float64], quat: NDArray[np.float64]) -> bool:
        """Keep a sample; True when one was held at ``t_ns`` already with another value
        (this one is then ignored, as tf2 does)."""
        held = self.samples.add(t_ns, (trans, quat))
        return held is not None and not (
            np.array_equal(held[0], trans) and abs(float(held[1] @ quat)) >= 1 - 1e-12
        )

    def at(self, t_ns: int) -> Lookup:
        (trans, quat), method, gap = self.samples.at(t_ns, _blend)
        return Lookup(to_matrix(trans, quat), method, gap)


def _frame(name: str) -> str:
    return name.lstrip("/")


QUATERNION_TOLERANCE = 0.01  # |x² + y² + z² + w² - 1| above this is not a rotation (tf2's)


class TfBuffer:
    """Edges parent -> child from /tf (dynamic) and /tf_static (static).

    A quaternion within tf2's tolerance of unit length is normalised. One further from it
    is not a rotation: tf2 ignores such a transform, and so a pose through its edge may
    be another moment's. A lookup through such an edge, or through a frame whose parent
    changes, is refused, naming the transform."""

    def __init__(self) -> None:
        # child frame -> (parent, the values it was published with: (from time, T))
        self.static: dict[str, tuple[str, list[tuple[int, NDArray[np.float64]]]]] = {}
        self.dynamic: dict[str, _Edge] = {}
        self.bad: dict[str, str] = {}  # child frame -> its first refused transform
        # child frame -> how its static transform first changed when published again
        self.static_changed: dict[str, str] = {}
        # child frame -> its dynamic samples at a time already held, with another value
        self.repeated: dict[str, int] = {}

    def add_transform(
        self,
        parent: str,
        child: str,
        t_ns: int,
        trans: Any,
        rot: Any,
        static: bool,
        topic: str = "",
    ) -> None:
        tr = np.array([trans.x, trans.y, trans.z], dtype=np.float64)
        q = np.array([rot.x, rot.y, rot.z, rot.w], dtype=np.float64)
        parent, child = _frame(parent), _frame(child)
        norm2 = float(q @ q)
        if abs(norm2 - 1.0) > QUATERNION_TOLERANCE:  # NaN passes, and is said at lookup
            where = topic or ("/tf_static" if static else "/tf")
            self.bad.setdefault(
                child,
                f"{where} at t={t_ns / 1e9:.3f} s: {parent} -> {child}: quaternion "
                f"({', '.join(f'{v:.4g}' for v in q)}) of norm {np.sqrt(norm2):.4g} is not a "
                "rotation (tf2 ignores such a transform)",
            )
            return
        q /= np.sqrt(norm2)
        if static:
            self._add_static(parent, child, t_ns, to_matrix(tr, q))
            return
        edge = self.dynamic.setdefault(child, _Edge(parent))
        if edge.parent == parent:
            if edge.add(t_ns, tr, q):
                self.repeated[child] = self.repeated.get(child, 0) + 1
        else:  # tf2 follows a frame to another parent in time; this buffer does not
            where = topic or "/tf"
            self.bad.setdefault(
                child,
                f"{where} at t={t_ns / 1e9:.3f} s: {child} moves from parent {edge.parent} "
                f"to {parent} (a re-parented frame is not supported)",
            )

    def add_message(self, msg: Any, static: bool, log_ns: int = 0) -> None:
        """A tf2_msgs/TFMessage (or the legacy tf/tfMessage). A static transform counts
        from ``log_ns``, when it was recorded (its stamp is often the publisher's start or
        0, and tf2 ignores it), or from its stamp when no log time is given."""
        for ts in msg.transforms:
            stamp = ts.header.stamp.sec * 1_000_000_000 + ts.header.stamp.nanosec
            self.add_transform(
                ts.header.frame_id,
                ts.child_frame_id,
                log_ns if static and log_ns else stamp,
                ts.transform.translation,
                ts.transform.rotation,
                static,
            )

    def _add_static(self, parent: str, child: str, t_ns: int, T: NDArray[np.float64]) -> None:
        """A static transform. Published again with another value (more than 0.1 mm or
        0.01 degrees), the new value holds from its time on and the earlier one before it
        (tf2 keeps only the last, for every time: a calibration updated mid-recording
        would move the captures before it too); the first change is noted. From another
        parent it replaces the edge for every time, as in tf2, and is noted so."""
        old = self.static.get(child)
        if old is None or old[0] != parent:
            if old is not None and child not in self.static_changed:
                self.static_changed[child] = (
                    f"/tf_static {old[0]} -> {child} published again at t={t_ns / 1e9:.3f} s "
                    f"from {parent}: every capture takes the last"
                )
            self.static[child] = (parent, [(t_ns, T)])
            return
        values = old[1]
        last = values[-1][1]
        moved_mm = float(np.linalg.norm(T[:3, 3] - last[:3, 3])) * 1e3
        cos = (np.trace(last[:3, :3].T @ T[:3, :3]) - 1) / 2
        turned_deg = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
        if moved_mm <= 0.1 and turned_deg <= 0.01:
            return
        values.append((t_ns, T))
        self.static_changed.setdefault(
            child,
            f"/tf_static {parent} -> {child} published again at t={t_ns / 1e9:.3f} s moved by "
            f"{moved_mm:.3g} mm and {turned_deg:.3g} deg: the captures from then on take the "
            "new value, those before the earlier one",
        )

    def static_at(self, child: str, t_ns: int) -> NDArray[np.float64]:
        """The static transform of ``child`` at t_ns: the last value published at or
        before it (the first value before any was)."""
        values = self.static[child][1]
        return next((T for t, T in reversed(values) if t <= t_ns), values[0][1])

    def chain(self, parent: str, child: str) -> list[str] | None:
        """Frames from child up to parent, or None if they are not connected (MtsError
        where the edge that would connect them had only transforms that are no rotation)."""
        frames, f = [child], child
        while f != parent:
            if f in self.dynamic:
                f = self.dynamic[f].parent
            elif f in self.static:
                f = self.static[f][0]
            elif f in self.bad:  # every transform of the edge was refused
                raise MtsError(self.bad[f])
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
        """T_parent_child at t_ns, composed along the chain; None if not connected.
        MtsError if an edge of the chain had a transform that is not a rotation."""
        frames = self.chain(_frame(parent), _frame(child))
        if frames is None:
            return None
        if bad := [self.bad[f] for f in frames[:-1] if f in self.bad]:
            raise MtsError(bad[0])
        T, method, gap = None, "static", 0
        for f in frames[:-1]:
            if f in self.dynamic:
                lk = self.dynamic[f].at(t_ns)
                edge = lk.T
                gap = max(gap, lk.gap_ns)
                method = max(method, lk.method, key=METHOD_RANK.index)  # the loosest
            else:  # the buffer's own array: not handed out
                edge = self.static_at(f, t_ns).copy()
            T = edge if T is None else edge @ T
        return Lookup(np.eye(4) if T is None else T, method, gap)
