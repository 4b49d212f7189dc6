"""One setting applied to one extracted trial (``replay.evaluate``): each metric and step
column a replay writes, on trials whose p is made exactly (no images, no files)."""

import math

import numpy as np
import pytest

from mts_eval.geometry import get_geometry
from mts_eval.replay import ReplayConfig, evaluate
from tests.trials import linear_p, trial_data

GEOM = get_geometry("harvey-2019")
LOGGED = {"segmenter": "logged", "gradient": "paper", "w1": 1, "w2": 0}


def run(data, **config):
    return evaluate(data, ReplayConfig(**{**LOGGED, **config}))


def test_a_camera_outside_the_subset_may_lack_p():
    """A camera subset's gradient needs the p of its own cameras only: a NaN p of a camera
    it leaves out does not make the step's gradient unknown; one of its own does."""
    p = linear_p([[0.5, 1.0, 2.0]] * 3)
    p[1, 0, 0] = np.nan  # camera 0 is not in the plus subset (1, 3, 4, 5, 7)
    p[2, 1, 0] = np.nan  # camera 1 is
    ev = run(trial_data(p), geometry="harvey-2019:cameras=plus", k_max=10, eps=0)
    assert np.all(np.isfinite(ev.steps["grad_norm"][:2]))
    assert np.isnan(ev.steps["grad_norm"][2])


def test_the_rule_scores_at_its_stop_and_the_final_move_needs_one_more_view():
    """k_max stops at step 2; with the authors' final move the trial ends one step later,
    which is recorded for k_max 2 and past the recording for k_max 3 (censored, said)."""
    p = linear_p([[0.0, 0.0, 3.0]] * 4)
    config = {"eps": 0, "p_max": 1, "queue_init": 0}
    assert run(trial_data(p), k_max=2, **config).metrics["steps"] == 2
    moved = run(trial_data(p), k_max=2, final_move=True, **config).metrics
    assert (moved["steps"], moved["stop_reason"], moved["censored"]) == (3, "k_max", False)
    past = run(trial_data(p), k_max=3, final_move=True, **config).metrics
    assert past["censored"] and past["steps"] == 3
    assert "stop at step 3 (k_max) needs the final move's view" in past["notes"]


def test_a_run_the_arm_could_not_continue_is_scored_at_its_end():
    """A recorded 3DMTS run that ended unreachable, before the rule would stop it, is
    scored at its last step with that reason; a run that ended otherwise is censored."""
    p = linear_p([[0.0, 0.0, 3.0]] * 4)
    p[:, GEOM.ref_index, 0] = [0.1, 0.15, 0.2, 0.25]
    config = {"eps": 0, "p_max": 1, "k_max": 50}
    ended = run(trial_data(p, recorded={"stop_reason": "unreachable"}), **config).metrics
    assert (ended["steps"], ended["stop_reason"], ended["censored"]) == (3, "unreachable", False)
    assert ended["delta_area_pct"] == pytest.approx(15.0)
    other = run(trial_data(p, recorded={"stop_reason": "k_max"}), **config).metrics
    assert other["censored"]


class CrossedRobot:
    """A robot whose camera poses at step 1 are partly out of reach (m = 0 there)."""

    def camera_manipulabilities(self, q, offsets, unreachable="raise"):
        assert unreachable == "zero"
        m = np.full(9, 0.1)
        m[8] = 0.0 if q[0] == 1 else 0.1
        return m


def test_a_step_with_one_camera_out_of_reach_is_counted_and_said():
    p = linear_p([[0.0, 0.0, 3.0]] * 3)
    q = np.arange(3, dtype=float)[:, None] * np.ones((1, 7))
    data = trial_data(p, q=q, robot=CrossedRobot())
    m = run(data, w1=0.8, w2=0.2, eps=0, k_max=2).metrics
    assert m["unreachable_steps"] == 1
    assert "m = 0 for camera poses out of reach at 1 step(s)" in m["notes"]


def test_with_a_moving_average_f_n_is_of_the_images_p():
    """The filter decides the stop (its p_ref reaches p_max 0.15 at step 3, at 0.16) but
    f_N is the measured p there, 0.2."""
    p = linear_p([[0.0, 0.0, 1.0]] * 6)
    m = run(trial_data(p), p_max=0.15, moving_average=True).metrics
    assert (m["steps"], m["stop_reason"]) == (3, "p_max")
    assert m["f_N"] == pytest.approx(0.2) and m["p_N"] == pytest.approx(0.2)


def test_half_centring_halves_both_angles():
    p = linear_p([[0.0, 0.0, 1.0]] * 2)
    centroid = np.array([[150.0, 60.0], [100.0, 140.0]])
    size = np.array([[224.0, 224.0]] * 2)
    data = trial_data(p, centroid=centroid, ref_size=size)
    full, half = (run(data, centring=c, k_max=1).steps for c in ("full", "half"))
    for k in ("d_roll", "d_pitch"):
        assert np.all(full[k] != 0)
        np.testing.assert_allclose(half[k], full[k] / 2)


def test_a_start_without_the_target_has_no_area_ratio():
    p = linear_p([[0.0, 0.0, 1.0]] * 3)
    p[0, GEOM.ref_index, 0] = 0.0
    m = run(trial_data(p), eps=0, k_max=2).metrics
    assert m["p_0"] == 0 and math.isnan(m["area_ratio"])
    assert m["delta_area_pct"] == pytest.approx(20.0)


def test_eps_above_gradient_counts_the_stopping_steps_own_norm():
    """The authors' queue (init 50) first averages the measured norms at step 5: norms
    1, 1, 1, 1, 1 stop it there by eps 1.5. Its own norm 2 exceeded eps, so the stop is
    not one of a gradient that never exceeded eps; with norm 1 there it is."""
    g = [[0.0, 0.0, 1.0]] * 5 + [[0.0, 0.0, 2.0]] * 2
    config = {"eps": 1.5, "p_max": 1, "queue_init": 50}
    m = run(trial_data(linear_p(g)), **config).metrics
    assert (m["steps"], m["stop_reason"], m["eps_above_gradient"]) == (5, "gradient", False)
    m = run(trial_data(linear_p([[0.0, 0.0, 1.0]] * 7)), **config).metrics
    assert (m["steps"], m["eps_above_gradient"]) == (5, True)


def test_a_first_view_without_p_is_censored():
    p = linear_p([[0.0, 0.0, 1.0]] * 3)
    p[0, GEOM.ref_index, 0] = np.nan
    m = run(trial_data(p), eps=0, k_max=2).metrics
    assert m["censored"] and "not known (NaN) at step 0" in m["notes"]


def test_steps_without_images_take_the_logged_gradient():
    """An authors' file has images at its first and last step only: the steps between
    move by the gradient the controller logged (p_ref logged), not one of zeros."""
    p = linear_p([[0.0, 0.0, 1.0]] * 4)
    from_log = np.array([False, True, True, False])
    logged = np.full((4, 3), np.nan)
    logged[1:3] = [[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]]
    data = trial_data(p, from_log=from_log, logged_grad=logged)
    s = run(data, eps=0, k_max=3).steps
    grad = np.stack([s["grad_x"], s["grad_y"], s["grad_z"]], axis=1)
    np.testing.assert_allclose(grad[1:3], logged[1:3])
    np.testing.assert_allclose(grad[[0, 3]], [[0, 0, 1]] * 2, atol=1e-12)


def test_the_angle_to_the_logged_move_falls_back_on_the_logged_pose_delta():
    """Where the controller logged no gradient, its estimate is compared with the move it
    logged (here 90 degrees off at step 1, 0 degrees at step 0 where both are logged)."""
    p = linear_p([[0.0, 0.0, 1.0]] * 2)
    grad = np.array([[0.0, 0.0, 2.0], [np.nan] * 3])
    delta = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    s = run(trial_data(p, logged_grad=grad, logged_delta=delta), k_max=1).steps
    np.testing.assert_allclose(s["angle_to_logged_deg"], [0.0, 90.0], atol=1e-9)


def test_the_offset_error_is_the_largest_of_the_cameras_used():
    """Camera 0 recorded 2 mm off and camera 1 5 mm off: the trial's offset error is
    5 mm; with a subset that leaves camera 1 out (the plus cameras do not hold 0 either),
    no camera it uses is placed, so NaN."""
    placed = {0: tuple(GEOM.offsets[0] + [0.002, 0, 0]), 1: tuple(GEOM.offsets[1] + [0, 0.005, 0])}
    data = trial_data(linear_p([[0.0, 0.0, 1.0]] * 2), camera_offsets=placed)
    assert run(data, k_max=1).metrics["offset_error_mm"] == pytest.approx(5.0)
    del placed[1]
    subset = run(data, k_max=1, geometry="harvey-2019:cameras=plus").metrics
    assert math.isnan(subset["offset_error_mm"])


def test_a_condition_named_like_a_metric_does_not_replace_it():
    data = trial_data(linear_p([[0.0, 0.0, 1.0]] * 3), condition={"steps": 7, "theta": 45})
    m = run(data, eps=0, k_max=2).metrics
    assert (m["steps"], m["condition_steps"], m["theta"]) == (2, 7, 45)


def test_m_without_joints_is_zero_and_said():
    """w2 > 0 on a trial without joints: f = w1 p + w2 * 0, assumed and noted."""
    m = run(trial_data(linear_p([[0.0, 0.0, 1.0]] * 2)), w1=0.8, w2=0.2, k_max=1).metrics
    assert "m 0 (the joint states lack the rig's robot's joints)" in m["assumed"]
    assert "m = 0 at every step: its joint vector is missing" in m["notes"]
    assert m["f_N"] == pytest.approx(0.8 * 0.2)


def test_a_weight_follows_the_other_only_when_that_one_is_given_alone():
    """w1 + w2 = 1 fills a weight given alone (in a setting, over the base); with both
    swept neither is derived, and a sweep then ranks and judges each on its own."""
    from mts_eval.replay.config import complete_weights, derived_weight, with_weights

    assert derived_weight({"w1"}) == "w2" and derived_weight({"w2", "eps"}) == "w1"
    assert derived_weight({"w1", "w2"}) is None and derived_weight({"eps"}) is None
    assert complete_weights(None, 0.25) == (0.75, 0.25) and complete_weights(None, None) == (
        None,
        None,
    )
    base = ReplayConfig(segmenter="logged", w2=0.3)
    assert with_weights({"w1": 0.5}, base) == {"w1": 0.5, "w2": 0.3}
    assert with_weights({"w1": 0.6}, ReplayConfig(segmenter="logged")) == {"w1": 0.6, "w2": 0.4}
    assert with_weights({"eps": 1.0}, base) == {"eps": 1.0}
