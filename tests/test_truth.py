"""The true gradient: computed by the simulator, recorded, read back, and scored by replay."""

import math
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from mts_eval.cli import main
from mts_eval.geometry import get_geometry
from mts_eval.importers import get_rig, open_trial
from mts_eval.kinematics import HOME_Q, default_robot
from mts_eval.model import LABEL_TARGET, GroundTruth, Step, Trial, TrueGradient
from mts_eval.replay import ReplayConfig, evaluate
from mts_eval.sim.recorder import FORMATS, write_trial
from mts_eval.sim.render import render, target_share
from mts_eval.sim.scene import NOMINAL, make_scene
from mts_eval.sim.truth import TRUTH_H, TRUTH_H_FINE, true_grad_p, true_gradient
from tests.trials import linear_p, make_trial, trial_data

GEOMETRIES = ["harvey-2019", "sphere:r=0.06,polar=30", "sphere:r=0.12,polar=30"]


def _linear_trial(spec, a, g, n_steps=4):
    """TrialData whose p is exactly linear in the camera position: p_i = a + g . v_i, and
    whose true gradient is g at both step sizes."""
    truth = np.repeat(np.stack([g, g])[None], n_steps, axis=0)
    return trial_data(linear_p([g] * n_steps, a, spec), spec, grad_true=truth)


@settings(max_examples=40, deadline=None)
@given(
    spec=st.sampled_from(GEOMETRIES),
    gradient=st.sampled_from(["paper", "relative"]),
    g=st.lists(st.floats(-2, 2), min_size=3, max_size=3).filter(lambda v: np.linalg.norm(v) > 1e-3),
)
def test_linear_p_gives_zero_angle_to_the_truth(spec, gradient, g):
    g = np.asarray(g)
    data = _linear_trial(spec, 0.5, g)
    ev = evaluate(data, ReplayConfig(segmenter="logged", gradient=gradient, w1=1, w2=0))
    assert np.all(ev.steps["angle_to_true_deg"] < 1e-6)
    assert np.allclose(ev.steps["length_ratio_true"], 1.0, rtol=1e-9)
    assert np.allclose(ev.steps["true_noise_floor_deg"], 0.0, atol=1e-6)
    assert np.allclose(ev.steps["grad_true_x"], g[0])


def _turn_z(degrees):
    a = math.radians(degrees)
    return np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0, 0, 1]])


def test_the_noise_floor_is_the_angle_between_the_two_step_sizes_truths():
    """true_noise_floor_deg: the angle between the true gradients at h and at h_fine
    (10 degrees apart), what quantisation and curvature alone cost; the array's estimate
    (30 degrees off the truth at h) and a single-view estimator's direction (50 degrees
    off it) are scored against the truth at h, not at h_fine."""
    g = np.array([1.0, 0.5, 0.0])  # in the plane the turns about z keep
    data = _linear_trial("harvey-2019", 0.5, g)
    truth = data.grad_true.copy()
    truth[:, 0] = g @ _turn_z(30).T
    truth[:, 1] = truth[:, 0] @ _turn_z(10).T
    n = len(truth)
    est = np.repeat((truth[0, 0] @ _turn_z(-50).T)[None], n, axis=0)
    data = replace(data, grad_true=truth, est_dir=est, est_pitch_roll=np.zeros((n, 2)))
    ev = evaluate(data, ReplayConfig(segmenter="logged", w1=1, w2=0))
    np.testing.assert_allclose(ev.steps["true_noise_floor_deg"], 10.0, rtol=1e-9)
    np.testing.assert_allclose(ev.steps["angle_to_true_deg"], 30.0, rtol=1e-9)
    np.testing.assert_allclose(ev.steps["est_angle_to_true_deg"], 50.0, rtol=1e-9)


def test_no_truth_gives_no_truth_columns():
    data = replace(_linear_trial("harvey-2019", 0.5, np.array([0.1, 0.2, 0.3])), grad_true=None)
    ev = evaluate(data, ReplayConfig(segmenter="logged", gradient="paper", w1=1, w2=0))
    assert "angle_to_true_deg" not in ev.steps


def test_a_trial_whose_final_p_is_not_known_is_censored_and_says_why():
    """A NaN p at the final view (a logged value the file left NaN) made dA NaN, and the
    means skipped it while counting the trial; now it is censored, with the reason."""
    data = _linear_trial("harvey-2019", 0.2, np.array([0.0, 0.0, 1.0]))
    data.p[-1, data.geometry.ref_index] = np.nan
    config = ReplayConfig(segmenter="logged", w1=1, w2=0, eps=0, k_max=3, p_max=1)
    metrics = evaluate(data, config).metrics
    assert metrics["censored"] and "not known (NaN) at step 3" in metrics["notes"]
    data.p[-1, data.geometry.ref_index] = 0.2
    assert not evaluate(data, config).metrics["censored"]


def test_the_moving_average_drives_the_stop_but_does_not_score_the_trial():
    """With the authors' moving average, p_ref starts at p / 5: a trial whose view never
    changed scored delta-A = 80 % of its p. The filter now feeds the gradient and the
    stop only; p_0, p_N, delta-A and f_N are the images' p."""
    data = _linear_trial("harvey-2019", 0.2, np.array([0.0, 0.0, 1.0]), n_steps=6)
    config = ReplayConfig(segmenter="logged", w1=1, w2=0, p_max=0.2, moving_average=True)
    ev = evaluate(data, config)
    assert ev.steps["p_ref"].tolist() == pytest.approx([0.04, 0.08, 0.12, 0.16, 0.2, 0.2])
    assert ev.steps["p_ref_measured"].tolist() == [0.2] * 6
    m = ev.metrics
    assert (m["steps"], m["stop_reason"]) == (4, "p_max")  # the filtered p_ref reaches 0.2
    assert m["p_0"] == m["p_N"] == m["f_N"] == 0.2 and m["delta_area_pct"] == 0.0
    assert m["p_source"].endswith("moving average for the gradient and stop")


def test_true_gradient_of_an_unoccluded_target_matches_perspective():
    """Straight ahead of the camera, p of a round target of radius R at distance D goes as
    1/(D^2 - R^2), so dp/dz (moving toward it) = 2 D p / (D^2 - R^2)."""
    scene = make_scene(occluder_yz=None, seed=2)
    scene["target"]["radii"] = [0.04, 0.04, 0.04]
    scene["stem"]["length"] = 0.0
    geom = get_geometry("harvey-2019")
    pose = default_robot().frame_pose(HOME_Q)
    D = float(np.linalg.norm(np.asarray(NOMINAL) - pose[:3, 3]))
    p = target_share(scene, pose, *geom.image_size, geom.fov_deg)
    grad = true_grad_p(scene, pose, geom, 0.02)  # 2 cm: ~460 pixels change, few on the rim
    expected = 2 * D * p / (D**2 - 0.04**2)
    assert grad[2] == pytest.approx(expected, rel=0.03)
    assert abs(grad[0]) < 0.1 * grad[2] and abs(grad[1]) < 0.1 * grad[2]


@pytest.mark.parametrize(("seed", "size"), [(0, (224, 224)), (1, (240, 160)), (2, (160, 240))])
def test_target_share_equals_the_rendered_labels(seed, size):
    scene = make_scene(occluder_yz=(0.02 * seed, 0.01), theta_deg=30.0 * seed, seed=seed)
    fov = (62.2, 48.8)
    pose = default_robot().frame_pose(HOME_Q)
    _, labels, _ = render(scene, pose, *size, fov)
    assert labels.shape == size[::-1]
    share = target_share(scene, pose, *size, fov)
    assert share == np.count_nonzero(labels == LABEL_TARGET) / labels.size > 0


@pytest.mark.parametrize(("axis", "sign"), [(0, 1), (0, -1), (1, 1), (1, -1)])
def test_target_share_counts_a_target_cut_by_the_image_border(axis, sign):
    """The camera moved sideways until the target's centre lies on an image border: the
    target's pixels reach the border row or column, and every one of them is counted."""
    scene = make_scene(occluder_yz=None, seed=4)
    fov, size = (62.2, 48.8), (160, 120)
    pose = default_robot().frame_pose(HOME_Q)
    depth = float((np.asarray(NOMINAL) - pose[:3, 3]) @ pose[:3, 2])
    moved = pose.copy()
    moved[:3, 3] -= sign * depth * math.tan(math.radians(fov[axis] / 2)) * pose[:3, axis]
    _, labels, _ = render(scene, moved, *size, fov)
    target = labels == LABEL_TARGET
    border = target[:, -1 if sign > 0 else 0] if axis == 0 else target[-1 if sign > 0 else 0]
    assert border.any()
    assert target_share(scene, moved, *size, fov) == np.count_nonzero(target) / target.size


def test_the_noise_floor_compares_the_truth_at_two_step_sizes():
    scene = make_scene(occluder_yz=(0.02, 0.01), theta_deg=30.0, seed=1)
    geom = get_geometry("harvey-2019")
    pose = default_robot().frame_pose(HOME_Q)
    truth = true_gradient(scene, pose, geom)
    assert (truth.h, truth.h_fine) == (TRUTH_H, TRUTH_H_FINE)
    assert np.array_equal(truth.grad_p, true_grad_p(scene, pose, geom, TRUTH_H))
    assert np.array_equal(truth.grad_p_fine, true_grad_p(scene, pose, geom, TRUTH_H_FINE))
    assert not np.array_equal(truth.grad_p, truth.grad_p_fine)


def _with_truth(trial: Trial) -> Trial:
    rng = np.random.default_rng(5)
    steps = []
    for s in trial.steps:
        tg = TrueGradient(0.005, rng.normal(size=3), 0.002, rng.normal(size=3))
        gt = GroundTruth(s.ground_truth.labels, None, tg)
        steps.append(
            Step(
                s.index, s.t_ns, s.images, s.ee_pose, s.joint_names, s.joint_positions, s.logged, gt
            )
        )
    return replace(trial, steps=tuple(steps))


@pytest.mark.parametrize("fmt", FORMATS)
def test_true_gradient_round_trips_in_every_format(tmp_path, fmt):
    trial = _with_truth(make_trial(n_steps=2, size=(16, 12)))
    rig, geom = get_rig("harvey-2019"), get_geometry("harvey-2019")
    name = {"ros1": "t.bag", "mcap": "t.mcap", "mcap-ros1": "t.mcap"}.get(fmt, "t")
    path = write_trial(tmp_path / name, fmt, trial, rig, geom, {"method": "3dmts"})
    back = open_trial(path, rig).load()
    for a, b in zip(trial.steps, back.steps, strict=True):
        ta, tb = a.ground_truth.true_gradient, b.ground_truth.true_gradient
        assert (ta.h, ta.h_fine) == (tb.h, tb.h_fine)
        assert np.array_equal(ta.grad_p, tb.grad_p) and np.array_equal(
            ta.grad_p_fine, tb.grad_p_fine
        )


def test_a_capture_takes_the_true_gradient_nearest_it(tmp_path):
    """Another true-gradient record 20 ms before each capture (inside its window): the
    capture takes the one recorded with it, as it takes its logged values, not the first."""
    import json

    from tests.test_importers import _rewrite

    trial = _with_truth(make_trial(n_steps=3, size=(16, 12)))
    rig, geom = get_rig("harvey-2019"), get_geometry("harvey-2019")
    path = write_trial(tmp_path / "t.bag", "ros1", trial, rig, geom, {"method": "3dmts"})

    def early(topic, t, msg, t0):
        if topic != rig.truth_topic:
            return [(t, msg)]
        other = {**json.loads(msg.data), "grad_p": [9.0, 9.0, 9.0]}
        return [(t - 20_000_000, replace(msg, data=json.dumps(other))), (t, msg)]

    back = open_trial(_rewrite(path, tmp_path / "early.bag", early), rig).load()
    for a, b in zip(trial.steps, back.steps, strict=True):
        assert np.array_equal(
            a.ground_truth.true_gradient.grad_p, b.ground_truth.true_gradient.grad_p
        )


def test_simulated_trials_carry_the_truth_through_replay_and_report(sim_dataset, tmp_path):
    sim, rep, out = sim_dataset, tmp_path / "replay", tmp_path / "report"
    runner = CliRunner()
    res = runner.invoke(
        main, ["replay", str(sim), "--segmenter", "ground-truth", "--out", str(rep)]
    )
    assert res.exit_code == 0, res.output
    steps = pd.read_parquet(rep / "steps.parquet")
    mts = steps[steps["method"] == "3dmts"]
    assert mts["angle_to_true_deg"].notna().mean() > 0.9
    # ground-truth p on a 5 mm-scale field: the array is close to the truth on approach
    assert mts["angle_to_true_deg"].median() < 15
    assert math.isfinite(mts["true_noise_floor_deg"].median())
    res = runner.invoke(
        main, ["report", str(rep), "--by", "theta", "--max-trial-plots", "0", "--out", str(out)]
    )
    assert res.exit_code == 0, res.output
    errors = pd.read_csv(out / "gradient_error.csv")
    assert {"angle_median_deg", "angle_p90_deg", "length_ratio_median"} <= set(errors.columns)
    assert "angle to the true gradient" in (out / "table.md").read_text()


VEC = st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3).filter(
    lambda v: np.linalg.norm(v) > 1e-3
)


@settings(max_examples=80, deadline=None)
@given(a=VEC, b=VEC, s=st.floats(1e-3, 1e3))
def test_the_angle_and_length_ratio_of_two_gradients(a, b, s):
    """The angle is symmetric, in [0, 180], blind to length and 180 for opposite vectors;
    the length ratio scales with a; a zero or NaN gradient has neither (an estimate of
    zero scored 0 degrees would be a perfect score it did not earn)."""
    from mts_eval.method.accuracy import angle_deg, length_ratio

    a, b = np.array(a), np.array(b)
    angle = float(angle_deg(a, b))
    assert 0.0 <= angle <= 180.0
    assert float(angle_deg(b, a)) == pytest.approx(angle, abs=1e-9)
    assert float(angle_deg(s * a, b)) == pytest.approx(angle, abs=1e-6)
    assert float(angle_deg(a, -a)) == pytest.approx(180.0)
    assert float(length_ratio(s * a, a)) == pytest.approx(s)
    rows = angle_deg([a, np.zeros(3), a], [b, b, [np.nan, 0.0, 0.0]])
    assert rows[0] == pytest.approx(angle) and np.isnan(rows[1:]).all()
    assert np.isnan(length_ratio([a, a], [np.zeros(3), [np.nan, 0.0, 0.0]])).all()
