"""Group n time-stamped streams into captures: one message per stream, spread <= tolerance.

Like ROS message_filters' ApproximateTime, each message is used at most once and a set is
emitted only when every stream contributes. The oldest waiting message is dropped as soon
as some other stream can no longer supply a partner within the tolerance (its next message
is already later than oldest + tolerance). A set of heads within the tolerance is emitted
unless the streams whose next message lies nearer the set's latest time than their head
make, with their next messages, a tighter set (a smaller spread): then their heads belong
to a capture another stream missed (or a camera sent two images for one capture) and are
dropped. So a camera that missed a capture does not lend it its next image, whatever the
tolerance, and stays in step with the others. (With jitter near half the frame period
and a tolerance above it, frames are ambiguous: in a test at 20 Hz, ±20 ms and 45 ms,
3 % of the captures were dropped, said, and 1.5 % paired two frames; earliest first had
kept them all, but after a dropped frame it paired every later one.)
Streams are assumed to be ordered in time, as recorded.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Capture:
    """One matched set: per stream (time ns, payload); ``t_ns`` = the earliest time."""

    items: tuple[tuple[int, Any], ...]
    t_ns: int = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_ns", min(t for t, _ in self.items))

    @property
    def spread_ns(self) -> int:
        times = [t for t, _ in self.items]
        return max(times) - min(times)


@dataclass
class SyncStats:
    """How the grouping went: captures formed, messages dropped per stream, spreads."""

    captures: int = 0
    dropped: list[int] = field(default_factory=list)
    spreads_ns: list[int] = field(default_factory=list)
    dropped_at: list[tuple[int, int]] = field(default_factory=list)  # (stream, time ns)

    def incomplete(self, tolerance_ns: int) -> list[tuple[int, set[int]]]:
        """The dropped messages grouped into the captures they would have formed: each
        group's earliest time and the streams it does have (the others were missing)."""
        groups: list[tuple[int, set[int]]] = []
        for stream, t in sorted(self.dropped_at, key=lambda x: x[1]):
            if groups and t - groups[-1][0] <= tolerance_ns and stream not in groups[-1][1]:
                groups[-1][1].add(stream)
            else:
                groups.append((t, {stream}))
        return groups

    @property
    def max_spread_ns(self) -> int:
        return max(self.spreads_ns, default=0)


class ApproximateSync:
    """Streaming grouping; ``push`` returns the captures completed by that message."""

    def __init__(self, n_streams: int, tolerance_ns: int) -> None:
        self.queues: list[deque[tuple[int, Any]]] = [deque() for _ in range(n_streams)]
        self.last_seen: list[int | None] = [None] * n_streams
        self.tol = int(tolerance_ns)
        self.stats = SyncStats(dropped=[0] * n_streams)
        self.flushed = False  # no more messages: sets are decided on what is there

    def push(self, stream: int, t_ns: int, payload: Any) -> list[Capture]:
        self.queues[stream].append((t_ns, payload))
        self.last_seen[stream] = t_ns
        out = []
        while (cap := self._next()) is not None:
            out.append(cap)
        return out

    def _next(self) -> Capture | None:
        queues, tol = self.queues, self.tol
        while True:
            heads = [q[0][0] if q else None for q in queues]
            present = [t for t in heads if t is not None]
            if not present:
                return None
            t_min = min(present)
            j = heads.index(t_min)
            if len(present) == len(queues) and max(present) - t_min <= tol:
                farther = self._farther(max(present))
                if farther is None:  # a stream's next message may still match it better
                    return None
                if farther < 0:
                    cap = Capture(tuple(q.popleft() for q in queues))
                    self.stats.captures += 1
                    self.stats.spreads_ns.append(cap.spread_ns)
                    return cap
                self._drop(farther)
                continue
            if not self._unmatchable(t_min, j, heads):
                return None
            self._drop(j)

    def _drop(self, i: int) -> None:
        t_dropped, _ = self.queues[i].popleft()
        self.stats.dropped[i] += 1
        self.stats.dropped_at.append((i, t_dropped))

    def _farther(self, t_max: int) -> int | None:
        """Of a set of heads within the tolerance whose latest time is ``t_max``: a stream
        whose head is to be dropped, -1 when the set stands, None when a stream's next
        message is yet to come. The streams whose next message lies nearer ``t_max`` than
        their head are taken with their next instead if that set is tighter (a smaller
        spread): then their heads belong to a capture another stream missed."""
        heads = [q[0][0] for q in self.queues]
        horizon = max(t for t in self.last_seen if t is not None)
        moved = list(heads)
        for i, q in enumerate(self.queues):
            if heads[i] == t_max:
                continue  # a later message cannot be nearer
            if len(q) < 2:
                # a nearer one would be stamped before 2 t_max - head; the others' messages
                # read past that (and the tolerance) say that none is coming
                if not self.flushed and horizon <= 2 * t_max - heads[i] + self.tol:
                    return None
            elif abs(q[1][0] - t_max) < t_max - heads[i]:
                moved[i] = q[1][0]
        later = [i for i in range(len(heads)) if moved[i] != heads[i]]
        tighter = max(moved) - min(moved) < t_max - min(heads)
        return later[0] if later and tighter else -1

    def flush(self) -> list[Capture]:
        """End of stream: the sets that the waiting messages still form."""
        self.flushed = True
        out = []
        while (cap := self._next()) is not None:
            out.append(cap)
        return out

    def _unmatchable(self, t_min: int, j: int, heads: list[int | None]) -> bool:
        """True when some stream can no longer supply a partner for stream j's head."""
        limit = t_min + self.tol
        for i, t in enumerate(heads):
            latest = t if t is not None else self.last_seen[i]
            if i != j and latest is not None and latest > limit:
                return True
        return False

    def finish(self) -> SyncStats:
        """After ``flush``: whatever still waits is unmatched."""
        for i, q in enumerate(self.queues):
            self.stats.dropped[i] += len(q)
            self.stats.dropped_at += [(i, t) for t, _ in q]
            q.clear()
        return self.stats
