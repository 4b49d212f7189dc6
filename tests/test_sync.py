"""Approximate-time grouping with jittered and dropped frames."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mts_eval.importers.sync import ApproximateSync

MS = 1_000_000


def run(streams, tol_ms):
    """streams: per stream a list of times (ms); pushed in global time order."""
    events = sorted((t, s) for s, ts in enumerate(streams) for t in ts)
    sync = ApproximateSync(len(streams), tol_ms * MS)
    caps = []
    for t, s in events:
        caps += sync.push(s, int(t * MS), (s, t))
    caps += sync.flush()
    return caps, sync.finish()


def test_jittered_frames_group_exactly():
    rng = np.random.default_rng(0)
    base = np.arange(20) * 50.0
    streams = [base + rng.uniform(-5, 5, 20) for _ in range(9)]
    caps, stats = run(streams, 12)
    assert stats.captures == 20 and stats.dropped == [0] * 9
    for k, cap in enumerate(caps):
        assert [p[1] for _, p in cap.items] == [s[k] for s in streams]
    assert stats.max_spread_ns <= 10 * MS


def test_dropped_frames_are_counted():
    base = np.arange(10) * 50.0
    streams = [base.copy() for _ in range(4)]
    streams[2] = np.delete(base, [3, 7])  # camera 2 missed two triggers
    caps, stats = run(streams, 10)
    assert stats.captures == 8
    assert stats.dropped == [2, 2, 0, 2]
    assert [c.t_ns // MS for c in caps] == [0, 50, 100, 200, 250, 300, 400, 450]


def test_a_stream_that_stops_releases_the_others():
    base = np.arange(10) * 50.0
    _, stats = run([base, base[:4]], 10)
    assert stats.captures == 4 and stats.dropped == [6, 0]


# streams of a 20 Hz trigger: how many, how many frames, their jitter's seed, drop rate
STREAMS = {
    "n": st.integers(2, 6),
    "frames": st.integers(1, 30),
    "seed": st.integers(0, 10**6),
    "p_drop": st.floats(0, 0.5),
}


@settings(max_examples=60, deadline=None)
@given(**STREAMS)
def test_each_message_used_once_and_spread_within_tolerance(n, frames, seed, p_drop):
    rng = np.random.default_rng(seed)
    streams = []
    for _ in range(n):
        t = np.arange(frames) * 50.0 + rng.uniform(-8, 8, frames)
        streams.append(np.sort(t[rng.uniform(size=frames) >= p_drop]))
    caps, stats = run(streams, 20)
    used = sum(len(c.items) for c in caps)
    assert used + sum(stats.dropped) == sum(len(s) for s in streams)
    assert all(c.spread_ns <= 20 * MS for c in caps)
    complete = sum(1 for k in range(frames) if all(np.any(np.abs(s - k * 50) < 9) for s in streams))
    assert stats.captures >= complete


def _frames(n, frames, seed, p_drop, jitter=5.0):
    """Per stream (frame index, time ms) of a 20 Hz trigger, jittered, frames dropped."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        t = np.arange(frames) * 50.0 + rng.uniform(-jitter, jitter, frames)
        keep = rng.uniform(size=frames) >= p_drop
        out.append([(k, t[k]) for k in range(frames) if keep[k]])
    return out


def run_frames(streams, tol_ms):
    events = sorted((t, s, k) for s, fs in enumerate(streams) for k, t in fs)
    sync = ApproximateSync(len(streams), tol_ms * MS)
    caps = []
    for t, s, k in events:
        caps += sync.push(s, int(t * MS), k)
    return caps + sync.flush(), sync.finish()


def test_a_wide_tolerance_does_not_lend_a_missed_capture_the_next_image():
    """Stream 2 misses frame 3. With the authors' 0.4 s slop as tolerance, earliest-first
    matching took stream 2's frame 4 into capture 3, and stream 2 stayed a frame behind
    for the rest; now capture 3 is dropped and every capture holds one frame."""
    streams = [[(k, k * 50.0) for k in range(10)] for _ in range(4)]
    streams[2] = [f for f in streams[2] if f[0] != 3]
    caps, stats = run_frames(streams, 400)
    assert [{k for _, k in c.items} for c in caps] == [{k} for k in range(10) if k != 3]
    assert stats.dropped == [1, 1, 0, 1]


def test_of_two_images_in_one_window_the_nearer_is_used():
    streams = [[(0, 0.0), (1, 10.0)], [(1, 12.0)], [(1, 12.0)]]
    caps, stats = run_frames(streams, 25)
    assert [k for _, k in caps[0].items] == [1, 1, 1] and stats.dropped == [1, 0, 0]


@settings(max_examples=60, deadline=None)
@given(**STREAMS, tol=st.floats(12, 300))
def test_one_camera_missing_frames_never_mixes_them_whatever_the_tolerance(
    n, frames, seed, p_drop, tol
):
    """One stream misses frames (the others have all; jitter 5 ms at 50 ms): at any
    tolerance every capture holds one frame, and every frame it has is a capture. (Where
    two streams miss neighbouring frames and the tolerance exceeds the period less the
    jitter, their images can pair: the sync tolerance's share of the period says so.)"""
    streams = _frames(1, frames, seed, p_drop) + _frames(n - 1, frames, seed + 1, 0.0)
    caps, _ = run_frames(streams, tol)
    assert all(len({k for _, k in c.items}) == 1 for c in caps)
    assert [c.items[0][1] for c in caps] == [k for k, _ in streams[0]]


@settings(max_examples=60, deadline=None)
@given(n=st.integers(2, 9), frames=st.integers(1, 30), seed=st.integers(0, 10**6))
def test_jitter_up_to_a_quarter_period_loses_and_mixes_nothing(n, frames, seed):
    """The rig's default: 20 Hz, 25 ms tolerance; cameras jittered by up to ±12 ms and
    none missing a frame: every frame is one capture of its own images."""
    streams = _frames(n, frames, seed, 0.0, jitter=12.0)
    caps, stats = run_frames(streams, 25)
    assert [{k for _, k in c.items} for c in caps] == [{k} for k in range(frames)]
    assert sum(stats.dropped) == 0


def test_a_spread_of_exactly_the_tolerance_groups():
    """The tolerance is inclusive (spread <= tolerance, as the rig profile's
    ``sync_tolerance`` is documented): images exactly that far apart are one capture, one
    nanosecond further they are not."""
    _, stats = run([[0.0, 100.0], [10.0, 110.0]], 10)
    assert stats.captures == 2 and stats.spreads_ns == [10 * MS, 10 * MS]
    sync = ApproximateSync(2, 10 * MS)
    got = [*sync.push(0, 0, "a"), *sync.push(1, 10 * MS + 1, "b"), *sync.flush()]
    assert got == [] and sync.finish().dropped == [1, 1]


def test_ties_keep_the_heads_as_documented():
    """The boundaries of the rules, each as the module says: a stream whose latest image
    lies exactly the tolerance after the oldest head can still partner it (a third camera
    exactly that late too makes the capture); a next image only as near the set's latest
    time as the head is not taken instead of it; and a set the next images would make
    only as tight (not tighter) stands."""
    caps, stats = run([[0.0], [10.0], [10.0]], 10)
    assert stats.captures == 1 and [t for t, _ in caps[0].items] == [0, 10 * MS, 10 * MS]
    # 21 lies as near 11 as the head 1 does: with it (and 16 for 0) the set would be
    # tighter, but it is not nearer, so the heads stand
    caps, _ = run([[1.0, 21.0], [11.0], [0.0, 16.0]], 15)
    assert [t for t, _ in caps[0].items] == [1 * MS, 11 * MS, 0]
    caps, stats = run([[0.0, 11.0], [10.0], [1.0, 20.0]], 15)  # 11, 10, 1: spread 10 again
    assert [t for t, _ in caps[0].items] == [0, 10 * MS, 1 * MS]


def test_a_capture_is_at_its_earliest_image_and_drops_group_per_capture():
    """A capture's time is its earliest image's (the time its pose is looked up at); the
    dropped images are grouped into the captures they would have formed, one image per
    camera each: two drops of one camera within the tolerance are two captures."""
    caps, stats = run([[0.0, 100.0], [4.0, 103.0], [2.0]], 10)
    assert [c.t_ns for c in caps] == [0] and caps[0].spread_ns == 4 * MS
    assert stats.incomplete(10 * MS) == [(100 * MS, {0, 1})]
    from mts_eval.importers.sync import SyncStats

    two = SyncStats(dropped_at=[(0, 0), (0, 5 * MS), (1, 6 * MS)])
    assert two.incomplete(10 * MS) == [(0, {0}), (5 * MS, {0, 1})]


@settings(max_examples=200, deadline=None)
@given(
    n=st.integers(2, 5),
    frames=st.integers(1, 20),
    seed=st.integers(0, 10**6),
    p_drop=st.floats(0, 0.5),
    jitter=st.floats(0, 25),
    tol=st.floats(1, 45),
)
def test_streaming_groups_as_if_every_message_were_known(n, frames, seed, p_drop, jitter, tol):
    """The synchroniser decides a set as messages arrive; it waits until no later message
    could change the decision, so the captures equal those made with all messages queued
    first (a law, for any jitter and tolerance)."""
    rng = np.random.default_rng(seed)
    streams = []
    for _ in range(n):
        t = np.arange(frames) * 50.0 + rng.uniform(-jitter, jitter, frames)
        streams.append(np.sort(np.round(t[rng.random(frames) >= p_drop], 3)))
    streamed, _ = run(streams, tol)
    known = ApproximateSync(n, int(tol * MS))
    for s, ts in enumerate(streams):
        known.queues[s].extend((int(t * MS), (s, t)) for t in ts)
        known.last_seen[s] = int(ts[-1] * MS) if len(ts) else None
    assert [c.items for c in streamed] == [c.items for c in known.flush()]
