"""The sample buffer behind tf and the joint states: exact, interpolated and nearest
lookups, at times between samples as well as on them."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mts_eval.errors import MtsError
from mts_eval.importers.history import History, JointStates
from mts_eval.importers.tf import TfBuffer


def _v(x, y, z, w=None):
    return SimpleNamespace(x=x, y=y, z=z) if w is None else SimpleNamespace(x=x, y=y, z=z, w=w)


def _yaw(angle):  # a rotation about z as a quaternion
    return _v(0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2))


def test_tf_between_samples_is_linear_and_slerped():
    """Halfway between two samples: the mid translation and the mid rotation (slerp of
    a 90 degree yaw gives 45), 'interpolated' with the gap to the farther sample; on a
    sample: that sample, 'exact', gap 0; past the last: the last, 'nearest'."""
    tf = TfBuffer()
    tf.add_transform("base", "cam", 1_000, _v(0, 0, 0), _yaw(0.0), static=False)
    tf.add_transform("base", "cam", 3_000, _v(2, 4, -2), _yaw(math.pi / 2), static=False)
    mid = tf.lookup("base", "cam", 2_000)
    assert mid.method == "interpolated" and mid.gap_ns == 1_000
    assert mid.T[:3, 3] == pytest.approx([1, 2, -1], abs=1e-12)
    assert math.atan2(mid.T[1, 0], mid.T[0, 0]) == pytest.approx(math.pi / 4, abs=1e-12)
    quarter = tf.lookup("base", "cam", 1_500)
    assert quarter.T[:3, 3] == pytest.approx([0.5, 1, -0.5], abs=1e-12)
    assert math.atan2(quarter.T[1, 0], quarter.T[0, 0]) == pytest.approx(math.pi / 8, abs=1e-12)
    on = tf.lookup("base", "cam", 3_000)
    assert on.method == "exact" and on.gap_ns == 0 and on.T[:3, 3] == pytest.approx([2, 4, -2])
    past = tf.lookup("base", "cam", 3_500)
    assert past.method == "nearest" and past.gap_ns == 500
    assert past.T[:3, 3] == pytest.approx([2, 4, -2])


def test_a_chain_reports_its_loosest_edge():
    tf = TfBuffer()
    tf.add_transform("world", "base", 0, _v(1, 0, 0), _yaw(0.0), static=True)
    tf.add_transform("base", "arm", 10, _v(0, 0, 0), _yaw(0.0), static=False)
    tf.add_transform("base", "arm", 30, _v(0, 0, 2), _yaw(0.0), static=False)
    tf.add_transform("arm", "cam", 20, _v(0, 1, 0), _yaw(0.0), static=False)
    exact_and_blend = tf.lookup("world", "cam", 20)
    assert exact_and_blend.method == "interpolated"
    assert exact_and_blend.T[:3, 3] == pytest.approx([1, 1, 1])
    assert tf.lookup("world", "cam", 40).method == "nearest"
    assert tf.lookup("world", "base", 5).method == "static"
    # the loosest edge first in the chain: arm -> cam past its one sample, base -> arm exact
    loose_first = tf.lookup("world", "cam", 30)
    assert (loose_first.method, loose_first.gap_ns) == ("nearest", 10)


def test_a_chain_is_ready_when_its_slowest_edge_has_reached_a_time():
    tf = TfBuffer()
    for t in (0, 50, 100):
        tf.add_transform("base", "arm", t, _v(0, 0, 0), _yaw(0.0), static=False)
    for t in (0, 50):
        tf.add_transform("arm", "cam", t, _v(0, 0, 0), _yaw(0.0), static=False)
    assert tf.latest_ns("base", "cam") == 50 and tf.latest_ns("base", "arm") == 100


def test_a_near_unit_quaternion_is_normalised_and_a_far_one_refused():
    """Within tf2's tolerance of unit length (|x² + y² + z² + w² - 1| <= 0.01) a quaternion
    is normalised before it is interpolated: the pose equals the unit quaternion's. Beyond
    it (1.02) it is no rotation, and a lookup through it is refused."""

    def q(angle, scale):
        return _v(*(scale * c for c in (0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2))))

    poses = []
    for scale in (1.0, math.sqrt(1.008)):
        tf = TfBuffer()
        tf.add_transform("base", "cam", 0, _v(0, 0, 0), q(0.2, scale), static=False)
        tf.add_transform("base", "cam", 10, _v(0, 0, 0), q(1.4, scale), static=False)
        poses.append(tf.lookup("base", "cam", 3).T)
    assert np.allclose(poses[0], poses[1], rtol=0, atol=1e-12)
    tf = TfBuffer()
    tf.add_transform("base", "cam", 0, _v(0, 0, 0), q(0.2, math.sqrt(1.02)), static=False)
    with pytest.raises(MtsError, match="not a rotation"):
        tf.lookup("base", "cam", 0)


def test_a_repeated_time_keeps_the_first_sample_and_counts_another_value():
    """A second sample at a time already held is ignored, as tf2 does (TF_REPEATED_DATA):
    both kept, a lookup at that time took the first and one just after it blended from
    the second. One with another value is counted (the import says it); a duplicate not."""
    h = History()
    assert h.add(10, 1.0) is None and h.add(20, 2.0) is None
    assert h.add(10, 5.0) == 1.0
    blend = lambda a, b, s: a + s * (b - a)  # noqa: E731
    assert h.at(10, blend)[0] == 1.0 and h.at(15, blend)[0] == pytest.approx(1.5)
    tf = TfBuffer()
    for x in (1, 1, 5):
        tf.add_transform("base", "cam", 10, _v(x, 0, 0), _yaw(0.0), static=False)
    tf.add_transform("base", "cam", 10, _v(1, 0, 0), _yaw(0.3), static=False)  # turned
    tf.add_transform("base", "cam", 10, _v(1, 0, 0), _v(0, 0, 0, -1.0), static=False)  # -q
    tf.add_transform("base", "cam", 20, _v(3, 0, 0), _yaw(0.0), static=False)
    assert tf.repeated == {"cam": 2}
    assert tf.lookup("base", "cam", 15).T[0, 3] == pytest.approx(2.0)
    js = JointStates()
    for q in (0.0, 0.0, 9.0):
        js.add(10, ("a",), np.array([q]))
    assert js.repeated == 1 and js.at(10)[0][1].tolist() == [0.0]


def test_a_full_history_drops_its_oldest_sample():
    h = History(cap=3)
    for t in range(5):
        h.add(t, float(t))
    assert h.times == [2, 3, 4]
    assert h.at(4, lambda a, b, s: a)[:2] == (4.0, "exact")


def test_a_chain_composes_parent_to_child_in_order():
    """T_world_cam = T_world_base T_base_arm T_arm_cam, each edge a rotation (about three
    different axes) and a translation: composed in the other order (a mutant that did so
    passed every test before, whose chains only translated) the camera lands elsewhere."""
    from mts_eval.transforms import to_matrix

    edges = [  # parent, child, translation, quaternion (x, y, z, w), static
        ("world", "base", (1.0, 0.0, 0.0), (0.0, 0.0, math.sin(0.4), math.cos(0.4)), True),
        ("base", "arm", (0.0, 2.0, 0.5), (math.sin(0.3), 0.0, 0.0, math.cos(0.3)), False),
        ("arm", "cam", (0.1, 0.0, 0.3), (0.0, math.sin(-0.6), 0.0, math.cos(-0.6)), True),
    ]
    tf = TfBuffer()
    want = np.eye(4)
    for parent, child, t, q, static in edges:
        tf.add_transform(parent, child, 0, _v(*t), _v(*q), static=static)
        want = want @ to_matrix(np.array(t), np.array(q))
    got = tf.lookup("world", "cam", 0)
    assert got.method == "exact"
    np.testing.assert_allclose(got.T, want, atol=1e-12)
    base_cam = tf.lookup("base", "cam", 0).T
    np.testing.assert_allclose(tf.lookup("world", "base", 0).T @ base_cam, want, atol=1e-12)


def test_a_re_parented_frame_is_refused_not_mixed():
    """Before, samples of cam under a second parent joined the first parent's edge."""
    tf = TfBuffer()
    tf.add_transform("base", "cam", 0, _v(0, 0, 0), _yaw(0.0), static=False)
    tf.add_transform("base", "arm", 0, _v(1, 0, 0), _yaw(0.0), static=False)
    tf.add_transform("arm", "cam", 2_000_000_000, _v(5, 0, 0), _yaw(0.0), static=False)
    with pytest.raises(MtsError, match=r"/tf at t=2.000 s: cam moves from parent base to arm"):
        tf.lookup("base", "cam", 1)
    assert tf.lookup("base", "arm", 1).T[0, 3] == 1.0


def test_a_static_transform_published_again_holds_from_its_time():
    """Values 1 (t=10), the same again (t=20: no change), 3 (t=30): before 30 the first
    holds, earlier than its own time too; from 30 on the new one. From another parent, a
    static edge is replaced for every time, as in tf2. Both are noted once."""
    tf = TfBuffer()
    for t, x in ((10, 1.0), (20, 1.0), (30, 3.0)):
        tf.add_transform("base", "cam", t, _v(x, 0, 0), _yaw(0.0), static=True)
    assert [tf.lookup("base", "cam", t).T[0, 3] for t in (0, 10, 29, 30, 99)] == [1, 1, 1, 3, 3]
    assert tf.static_changed["cam"].startswith("/tf_static base -> cam published again at")
    tf.add_transform("world", "lens", 0, _v(1, 0, 0), _yaw(0.0), static=True)
    tf.add_transform("base", "lens", 50, _v(2, 0, 0), _yaw(0.0), static=True)
    assert tf.lookup("base", "lens", 0).T[0, 3] == 2 and tf.chain("world", "lens") is None
    assert "from base: every capture takes the last" in tf.static_changed["lens"]


def test_joint_states_of_two_publishers_are_merged_by_name():
    """An arm driver (a, b) and a lift (c) on one topic, 5 ms apart: each is sampled on its
    own and a lookup joins them. Before, the nearer message was taken whole, so a capture
    next to the lift's message had no arm joints (m(q) then counted as 0)."""
    js = JointStates()
    for t in (0, 10, 20):
        js.add(t, ("a", "b"), np.array([t, -t], float))
        js.add(t + 5, ("c",), np.array([2.0 * (t + 5)]))
    assert js.reached(20) and not js.reached(26)
    (names, q), method, gap = js.at(10)
    assert names == ("a", "b", "c") and q.tolist() == [10.0, -10.0, 20.0]
    assert (method, gap) == ("interpolated", 5)
    (names, q), method, gap = js.at(25)
    assert q.tolist() == [20.0, -20.0, 50.0] and (method, gap) == ("nearest", 5)


def test_a_joint_in_two_sets_takes_the_nearer_and_a_one_off_set_is_constant():
    js = JointStates()
    js.add(0, ("g",), np.array([7.0]))  # latched once, then silent
    for t in range(0, 3_000_000_000, 100_000_000):
        js.add(t, ("a", "g"), np.array([1.0, 3.0]))
    assert js.reached(2_900_000_000)  # the silent set is not waited for
    (names, q), method, gap = js.at(2_900_000_000)
    assert dict(zip(names, q.tolist(), strict=True)) == {"g": 3.0, "a": 1.0}
    assert (method, gap) == ("exact", 0)
    fresh = JointStates()
    fresh.add(0, ("g",), np.array([7.0]))
    fresh.add(100, ("a",), np.array([1.0]))
    assert not fresh.reached(50)  # g may still publish: not yet known to be constant
    assert fresh.at(50)[1:] == ("nearest", 50)
    nearer = JointStates()  # g from a set sampled at the lookup's time, and one 500 ns off
    for t in (0, 1000):
        nearer.add(t, ("a", "g"), np.array([0.0, 1.0]))
    for t in (500, 600):
        nearer.add(t, ("g",), np.array([9.0]))
    (names, q), _, _ = nearer.at(500)
    assert dict(zip(names, q.tolist(), strict=True)) == {"a": 0.0, "g": 9.0}


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.integers(0, 10**6), min_size=1, max_size=20, unique=True),
    st.integers(-10, 2 * 10**6),
)
def test_history_is_exact_on_samples_and_bounded_between(times, t):
    """For samples v = t (a linear signal): every lookup inside the span returns t itself
    (exact on a sample, linear between two, bridged across a hole), and outside it the
    end sample."""
    h = History()
    for s in sorted(times, key=lambda s: (s * 7919) % 1009):  # added out of order
        h.add(s, float(s))
    value, method, gap = h.at(t, lambda a, b, s: a + s * (b - a))
    lo, hi = min(times), max(times)
    if lo <= t <= hi:
        assert value == pytest.approx(t, abs=1e-6)
        if t in times:
            assert method == "exact"
        else:  # a hole: the bracket is more than 3 mean spacings wide
            t0, t1 = max(s for s in times if s < t), min(s for s in times if s > t)
            hole = (t1 - t0) * (len(times) - 1) > 3 * (hi - lo)
            assert method == ("bridged" if hole else "interpolated")
            assert gap == (min if hole else max)(t - t0, t1 - t)
    else:
        assert value == (lo if t < lo else hi) and method == "nearest"
        assert gap == abs(value - t)
