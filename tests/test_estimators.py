"""Single-view estimators: mask-moments fitted exactly where the data is linear, an ONNX
network whose output is known, and the single-view study end to end through the CLI."""

import json

import cv2
import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from mts_eval.cli import main
from mts_eval.errors import MtsError
from mts_eval.estimators import get_estimator, unit
from mts_eval.estimators.moments import FEATURES, TARGETS, MomentsModel, features, fit
from mts_eval.segment import get_segmenter
from tests.synthetic import pepper_image


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _export(folder, n=30, coef=None, seed=0):
    """An export-shaped folder (data/train.parquet, val) of synthetic views whose targets
    are exactly phi @ coef, phi from the default segmenter."""
    seg = get_segmenter("rotated-hsv-gaussian")
    rows = []
    for k in range(n):
        rgb, _ = pepper_image(seed + k)
        phi = features(seg.segment(rgb), rgb.shape)
        png = cv2.imencode(".png", rgb[..., ::-1])[1].tobytes()
        y = phi @ coef
        rows.append({"image": {"bytes": png, "path": None}, **dict(zip(TARGETS, y, strict=True))})
    (folder / "data").mkdir(parents=True)
    table = pd.DataFrame(rows)
    table[: n - 8].to_parquet(folder / "data" / "train.parquet")
    table[n - 8 :].to_parquet(folder / "data" / "val.parquet")
    return table


def test_mask_moments_features_are_the_masks_moments():
    mask = np.zeros((100, 200), np.uint8)
    mask[20:40, 150:170] = 255  # 400 pixels centred at (159.5, 29.5)
    from mts_eval.segment.base import from_mask

    phi = features(from_mask(mask), mask.shape)
    p = 400 / 20000
    u, v = (159.5 - 100) / 100, (29.5 - 50) / 50
    s = np.sqrt(p)
    assert phi == pytest.approx([1, u, v, s, u * s, v * s, p], abs=1e-12)


def test_fit_recovers_linear_targets_exactly(tmp_path):
    """Targets linear in phi: least squares gives the coefficients back, to rounding."""
    coef = np.random.default_rng(3).normal(size=(len(FEATURES), len(TARGETS)))
    _export(tmp_path / "x", coef=coef)
    model = fit(tmp_path / "x")
    assert model.coef == pytest.approx(coef, abs=1e-8)
    assert model.fit["n_train"] == 22 and model.fit["n_val"] == 8
    assert model.fit["median_angle_val_deg"] == pytest.approx(0, abs=1e-6)
    res = run("estimator", "fit", tmp_path / "x", "--out", tmp_path / "m.toml")
    assert res.exit_code == 0, res.output
    assert "val: 8 examples, median angle to the array's direction 0.00 deg" in res.output
    est = get_estimator(f"mask-moments:model={tmp_path / 'm.toml'}")
    rgb, _ = pepper_image(99)
    phi = features(get_segmenter("rotated-hsv-gaussian").segment(rgb), rgb.shape)
    out = est.estimate(rgb)
    assert out.direction == pytest.approx(unit((phi @ coef)[:3]), abs=1e-9)
    assert out.pitch == pytest.approx((phi @ coef)[3], abs=1e-9)
    again = run("estimator", "fit", tmp_path / "x", "--out", tmp_path / "m.toml")
    assert again.exit_code == 2 and "exists; use --force" in again.output


def test_pitch_and_roll_are_fitted_where_the_export_knows_them(tmp_path):
    """Examples without pitch and roll (NaN: no target in the reference image) are left
    out of those two fits, not scored as 0 (which pulled the fit toward no rotation), and
    the fit says how many it used; the direction uses every example."""
    coef = np.random.default_rng(4).normal(size=(len(FEATURES), len(TARGETS)))
    table = _export(tmp_path / "x", coef=coef)
    train = table[:22].copy()
    train.loc[train.index[:5], ["d_pitch", "d_roll"]] = np.nan
    train.to_parquet(tmp_path / "x" / "data" / "train.parquet")
    model = fit(tmp_path / "x")
    assert model.coef == pytest.approx(coef, abs=1e-8)
    assert model.fit["n_train"] == 22 and model.fit["n_train_pitch_roll"] == 17
    res = run("estimator", "fit", tmp_path / "x", "--out", tmp_path / "m.toml")
    assert "pitch and roll fitted on 17 of them (5 without" in res.output, res.output
    train.loc[train.index[:16], "d_roll"] = np.nan
    train.to_parquet(tmp_path / "x" / "data" / "train.parquet")
    with pytest.raises(MtsError, match=r"6 training example\(s\) with a known d_roll; at least 7"):
        fit(tmp_path / "x")


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_direction_with_a_component_not_finite_is_no_direction(bad):
    """[NaN, a, b] gave the direction of [0, a, b]: a network's unusable output moved the
    single-view loop; now it is no direction (it stops), as an infinite component was."""
    assert unit(np.array([bad, 0.6, 0.8])).tolist() == [0.0, 0.0, 0.0]
    assert unit(np.array([0.0, 3.0, 4.0])).tolist() == [0.0, 0.6, 0.8]


def test_fit_refuses_what_it_cannot_fit(tmp_path):
    res = run("estimator", "fit", tmp_path, "--out", tmp_path / "m.toml")
    assert res.exit_code == 2 and "no data/train.parquet" in res.output
    _export(tmp_path / "few", n=12, coef=np.ones((len(FEATURES), len(TARGETS))))
    res = run("estimator", "fit", tmp_path / "few", "--out", tmp_path / "m.toml")
    assert res.exit_code == 2 and "at least 7 are needed" in res.output
    (tmp_path / "bad.toml").write_text("segmenter = 1\n")
    with pytest.raises(MtsError, match="not a mask-moments model"):
        get_estimator(f"mask-moments:model={tmp_path / 'bad.toml'}")
    # a NaN coefficient would make every estimate NaN: refused
    model = MomentsModel("ground-truth", np.ones((len(FEATURES), len(TARGETS))), {})
    (tmp_path / "nan.toml").write_text(model.to_toml().replace("1.0", "nan", 1))
    with pytest.raises(MtsError, match=r"a coefficient is NaN or infinite"):
        get_estimator(f"mask-moments:model={tmp_path / 'nan.toml'}")
    with pytest.raises(MtsError, match="unknown estimator 'nope'"):
        get_estimator("nope")


def _tiny_onnx(path, weights):
    """A network: the mean of each input channel over the image, times ``weights`` (3 x k)."""
    import onnx
    from onnx import TensorProto, helper

    graph = helper.make_graph(
        [
            helper.make_node("ReduceMean", ["x"], ["m"], axes=[2, 3], keepdims=0),
            helper.make_node("MatMul", ["m", "w"], ["y"]),
        ],
        "tiny",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, None, None])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, weights.shape[1]])],
        [
            helper.make_tensor(
                "w", TensorProto.FLOAT, list(weights.shape), weights.astype(np.float32).ravel()
            )
        ],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))


def test_onnx_estimator_output_is_the_networks(tmp_path):
    """On a uniform image the tiny network outputs exactly the normalised channel means
    (in the authors' BGR order, ImageNet-standardised) times its weights."""
    weights = np.random.default_rng(1).normal(size=(3, 5))
    _tiny_onnx(tmp_path / "net.onnx", weights)
    rgb = np.empty((224, 224, 3), np.uint8)
    rgb[:] = (200, 40, 10)
    mean, std = np.array([0.485, 0.456, 0.406]), np.array([0.229, 0.224, 0.225])
    for spec, x in (
        ("", (np.array([10, 40, 200]) / 255 - mean) / std),  # bgr, imagenet (the defaults)
        (",channels=rgb,normalise=none", np.array([200, 40, 10]) / 255),
    ):
        est = get_estimator(f"onnx:model={tmp_path / 'net.onnx'}{spec}")
        out = est.estimate(rgb)
        y = x @ weights  # the network computes in float32: agreement to ~1e-5
        assert out.direction == pytest.approx(unit(y[:3]), abs=1e-4)
        assert (out.pitch, out.roll) == pytest.approx((y[3], y[4]), abs=1e-4)
    # four (or a classifier's 1000) outputs: the first three were taken as a direction
    _tiny_onnx(tmp_path / "four.onnx", weights[:, :4])
    with pytest.raises(MtsError, match="the network gives 4 numbers, not 3 or 5"):
        get_estimator(f"onnx:model={tmp_path / 'four.onnx'}").estimate(rgb)
    (tmp_path / "junk.onnx").write_bytes(b"not a network")
    with pytest.raises(MtsError, match="not a loadable ONNX model"):
        get_estimator(f"onnx:model={tmp_path / 'junk.onnx'}")


@pytest.mark.slow
def test_single_view_study_end_to_end(tmp_path):
    """3DMTS runs -> export -> mask-moments fit -> the single-view loop beside 3DMTS and
    naive on new scenes -> a report that scores the estimator and compares the dA."""
    train, test = tmp_path / "train", tmp_path / "test"
    common = ["--grid", "real", "--trials", "2", "--jobs", "2"]
    assert run("simulate", train, *common, "--seed", "1", "--method", "3dmts").exit_code == 0
    res = run("export", train, "--segmenter", "logged", "--out", tmp_path / "x")
    assert res.exit_code == 0, res.output
    res = run("estimator", "fit", tmp_path / "x", "--out", tmp_path / "m.toml")
    assert res.exit_code == 0, res.output
    spec = f"mask-moments:model={tmp_path / 'm.toml'}"
    methods = ["--method", "3dmts", "--method", "naive", "--method", "single-view"]
    res = run("simulate", test, *common, "--seed", "2", *methods, "--estimator", spec)
    assert res.exit_code == 0, res.output
    res = run("report", test, "--by", "theta", "--segmenter", "logged", "--estimator", spec,
              "--max-trial-plots", "0", "--out", tmp_path / "r")  # fmt: skip
    assert res.exit_code == 0, res.output
    trials = pd.read_csv(tmp_path / "r" / "trials.csv")
    sv = trials[trials["method"] == "single-view"]
    assert len(sv) == 2 and set(sv["stop_reason"]) <= {"p_max", "no_gain", "k_max", "no_direction"}
    mts = trials[trials["method"] == "3dmts"]
    assert mts["est_angle_to_true_deg"].between(0, 180).all()
    assert "Single view against the array" in res.output
    assert "estimator's median angle [deg]" in res.output
    doc = json.loads((test / "simulation.json").read_text())
    assert doc["estimator"] == spec
    bad = run("simulate", tmp_path / "b", *common, "--method", "single-view")
    assert bad.exit_code == 2 and "an estimator goes with the single-view method" in bad.output


def test_the_fit_is_scored_by_the_median_angle_of_its_directions():
    """median_angle_deg: the angle between each predicted direction (of any length) and
    the array's unit one, and their median: here 0, 30 and 90 degrees give 30."""
    import math

    from mts_eval.estimators.moments import median_angle_deg

    coef = np.zeros((len(FEATURES), len(TARGETS)))
    coef[1:4, :3] = 3.0 * np.eye(3)  # features u, v, sqrt_p become the direction, 3 x long
    model = MomentsModel("rotated-hsv-gaussian", coef, {})
    phi = np.zeros((3, len(FEATURES)))
    phi[:, 3] = 1.0  # every prediction along z
    a = math.radians(30)
    y = np.array([[0.0, 0.0, 1.0, 0, 0], [math.sin(a), 0.0, math.cos(a), 0, 0], [1.0, 0, 0, 0, 0]])
    assert median_angle_deg(model, phi, y) == pytest.approx(30.0)
    assert math.isnan(median_angle_deg(model, phi[:0], y[:0]))
