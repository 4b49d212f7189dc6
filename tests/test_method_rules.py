"""Stopping rule, moving-average filter, centring and the ascent step."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mts_eval.method import (
    MovingAverage,
    StoppingRule,
    ascent_step,
    centring_angles,
    centring_angles_all,
    first_stop,
    moving_average,
    objective,
    undecided_step,
    window_means,
)

NORMS = [3.0, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.5]
P_LOW = [0.1] * len(NORMS)


def test_paper_window_hand_worked():
    rule = StoppingRule(eps=1.5, p_max=0.4, window=5)
    # means: 3, 2.5, 2, 1.75, 1.6, then (2+1+1+1+1)/5 = 1.2 <= 1.5
    means = [rule.decide(NORMS[: k + 1], 0.1).window_mean for k in range(6)]
    assert means == pytest.approx([3.0, 2.5, 2.0, 1.75, 1.6, 1.2])
    assert first_stop(rule, NORMS, P_LOW) == (5, "gradient")


@pytest.mark.parametrize("init", [50.0, 1e5])
def test_authors_queue_hand_worked(init):
    rule = StoppingRule(eps=1.5, p_max=0.4, window=5, queue_init=init)
    # mean before pushing: k=5 sees (3,2,1,1,1) = 1.6 > 1.5; k=6 sees (2,1,1,1,1) = 1.2
    assert rule.decide(NORMS[:1], 0.1).window_mean == pytest.approx(init)
    assert rule.decide(NORMS[:4], 0.1).window_mean == pytest.approx((2 * init + 6) / 5)
    assert rule.decide(NORMS[:6], 0.1).window_mean == pytest.approx(1.6)
    assert first_stop(rule, NORMS, P_LOW) == (6, "gradient")


@settings(max_examples=80, deadline=None)
@given(
    norms=st.lists(st.floats(0, 10), min_size=1, max_size=40),
    window=st.integers(1, 9),
    queue_init=st.sampled_from([None, 50.0, 1e5]),
    eps=st.floats(0.1, 3.0),
    k_max=st.integers(0, 45),
    seed=st.integers(0, 1000),
)
def test_vectorised_stopping_equals_step_by_step(norms, window, queue_init, eps, k_max, seed):
    """window_means / first_stop over a recording == decide() applied at each step."""
    rng = np.random.default_rng(seed)
    p_refs = rng.uniform(0, 0.5, len(norms)).tolist()
    zero = (rng.uniform(size=len(norms)) < 0.1).tolist()
    rule = StoppingRule(eps, 0.4, k_max, window, queue_init, stop_on_zero_differences=True)
    steps = [rule.decide(norms[: k + 1], p_refs[k], zero[k]) for k in range(len(norms))]
    assert window_means(rule, norms).tolist() == [d.window_mean for d in steps]
    want = next(((k, d.reason) for k, d in enumerate(steps) if d.stop), None)
    assert first_stop(rule, norms, p_refs, zero) == want


def test_a_missing_gradient_leaves_the_rule_undecided_hand_worked():
    """A step without a gradient (NaN) made every window holding it NaN, which never
    compares <= eps: the rule ran on past where it may have stopped, unsaid."""
    rule = StoppingRule(eps=1.5, p_max=0.4, window=5, queue_init=50.0)
    norms = [10.0, 10.0, 10.0, math.nan] + [0.1] * 8
    # step 8's window is (nan, 0.1, 0.1, 0.1, 0.1): <= 1.5 if the missing norm is <= 7.1
    assert first_stop(rule, norms, [0.1] * 12) == (9, "gradient")  # as if it did not
    assert undecided_step(rule, norms, [0.1] * 12, (9, "gradient")) == 8
    # a missing norm beside large ones cannot bring the window down to eps: decided
    norms = [10.0, 10.0, 10.0, math.nan, 10.0] + [0.1] * 7
    found = first_stop(rule, norms, [0.1] * 12)
    assert found == (10, "gradient") and undecided_step(rule, norms, [0.1] * 12, found) is None


@settings(max_examples=120, deadline=None)
@given(
    norms=st.lists(st.one_of(st.floats(0, 10), st.just(math.nan)), min_size=1, max_size=30),
    window=st.integers(1, 7),
    queue_init=st.sampled_from([None, 50.0]),
    eps=st.floats(0.1, 3.0),
    k_max=st.integers(0, 35),
    fill=st.lists(st.floats(0, 20), min_size=30, max_size=30),
)
def test_an_undecided_rule_is_one_the_missing_norms_could_change(
    norms, window, queue_init, eps, k_max, fill
):
    """With every decision known (None), any non-negative values for the missing norms
    stop the rule at the same step; with step u undecided, zeros for them stop it at u."""
    rule = StoppingRule(eps, 0.4, k_max, window, queue_init)
    p_refs = [0.1] * len(norms)
    found = first_stop(rule, norms, p_refs)
    u = undecided_step(rule, norms, p_refs, found)
    filled = [f if math.isnan(n) else n for n, f in zip(norms, fill, strict=False)]
    zeros = [0.0 if math.isnan(n) else n for n in norms]
    if u is None:
        got = first_stop(rule, filled, p_refs)
        assert (got and got[0]) == (found and found[0])
    else:
        assert first_stop(rule, zeros, p_refs)[0] == u


def test_p_max_k_max_and_zero_differences():
    rule = StoppingRule(eps=1.5, p_max=0.4, window=5, k_max=3, queue_init=50.0)
    assert first_stop(rule, [9.0] * 6, [0.1, 0.2, 0.45, 0.5, 0.5, 0.5]) == (2, "p_max")
    assert first_stop(rule, [9.0] * 6, [0.1] * 6) == (3, "k_max")
    zero_rule = StoppingRule(queue_init=50.0, stop_on_zero_differences=True)
    assert first_stop(zero_rule, [9.0, 0.0], [0.1, 0.0], [False, True]) == (1, "no_target")


def test_never_stopping_is_none():
    assert first_stop(StoppingRule(eps=0.1, k_max=100), [5.0] * 10, [0.1] * 10) is None


def test_moving_average_starts_from_zero_and_holds_on_miss():
    hist = np.array([[0.5, 0.2], [0.5, 0.0], [0.5, 0.2]])
    out = moving_average(hist, window=5)
    assert out[:, 0] == pytest.approx([0.1, 0.2, 0.3])
    assert out[:, 1] == pytest.approx([0.04, 0.04, 0.08])  # the miss keeps 0.04
    state = MovingAverage.start(1, 5)
    for _ in range(7):
        state, filt = state.push([0.25])
    assert filt[0] == pytest.approx(0.25)
    for miss in (0.0, -1.0, math.nan):  # with the buffer full of readings, a miss holds it
        state, filt = state.push([miss])
        assert filt[0] == pytest.approx(0.25)


def test_centring_angles():
    assert centring_angles(None, (224, 224), (60, 60)) == (0.0, 0.0)
    roll, pitch = centring_angles((112.0, 56.0), (224, 224), (62.2, 48.8))
    assert roll == 0.0 and pitch == pytest.approx(math.radians(-48.8 / 4))
    assert centring_angles((113.0, 112.0), (224, 224), (60, 60), dead_band=0.01) == (0.0, 0.0)
    # an angle of exactly the dead band is not below it: kept, one at a time and in a batch
    at = math.radians(60 * (134.4 - 112) / 224)
    assert centring_angles((134.4, 134.4), (224, 224), (60, 60), dead_band=at) == (at, at)
    got = centring_angles_all(np.array([[134.4, 134.4]]), (224, 224), (60, 60), dead_band=at)
    assert got.tolist() == [[at, at]]


def test_objective_and_ascent():
    assert objective([0.2, 0.4], [0.1, 0.0], 0.8, 0.2) == pytest.approx([0.18, 0.32])
    assert ascent_step([1.0, 2.0, 3.0], [10.0, 0.0, -10.0], 0.001) == pytest.approx(
        [1.01, 2.0, 2.99]
    )


@settings(max_examples=60, deadline=None)
@given(
    cents=st.lists(
        st.one_of(st.none(), st.tuples(st.floats(-50, 700), st.floats(-50, 500))), max_size=20
    ),
    dead_band=st.sampled_from([0.0, 0.01, 0.2]),
)
def test_centring_angles_all_equals_one_at_a_time(cents, dead_band):
    arr = np.array([c if c is not None else (np.nan, np.nan) for c in cents]).reshape(-1, 2)
    got = centring_angles_all(arr, (640, 480), (62.2, 48.8), dead_band)
    want = [centring_angles(c, (640, 480), (62.2, 48.8), dead_band) for c in cents]
    assert [tuple(r) for r in got.tolist()] == want


def test_a_replay_setting_turns_into_the_rule_it_names():
    """queue_init 0 is the paper's window (the last min(W, k+1) norms), not a queue of
    zeros, which would stop every trial at step 0 (a mean of 0 <= eps); any other value
    is the authors' queue. Only what neither the setting nor the trial gives is assumed."""
    from mts_eval.replay import ReplayConfig
    from mts_eval.replay.config import DEFAULTS

    norms, p_refs = [5.0, 4.0, 3.0, 0.1, 0.1, 0.1], [0.1] * 6
    paper = ReplayConfig(eps=1.5, p_max=0.4, k_max=125, queue_init=0.0).rule()
    assert paper.queue_init is None and first_stop(paper, norms, p_refs) == (5, "gradient")
    authors = ReplayConfig(eps=1.5, p_max=0.4, k_max=125, queue_init=50.0).rule()
    assert authors.queue_init == 50.0 and first_stop(authors, norms, p_refs) is None
    recorded = {"eps": 1.0, "w1": 1.0, "w2": 0.0}
    assumed = ReplayConfig(p_max=0.3).assumed(recorded)
    assert set(assumed) == set(DEFAULTS) - {"eps", "w1", "w2", "p_max"}
