"""Segmenters: the fast Gaussian path equals a float reference, hsv-threshold equals the
authors' OpenCV calls, fit recovers a known Gaussian, sweeps equal per-tau runs."""

import math
import warnings
from importlib.metadata import EntryPoint

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mts_eval.segment as segment_pkg
from mts_eval.cli import main
from mts_eval.errors import MtsError
from mts_eval.images import contiguous_rgb
from mts_eval.model import LABEL_TARGET
from mts_eval.segment import GaussianModel, fit, get_segmenter, segment_batch
from mts_eval.segment.base import sweep_batch
from mts_eval.segment.colour_table import colour_hull
from mts_eval.segment.evaluate import evaluate_tau_grid
from mts_eval.segment.gaussian import RotatedHsvGaussian
from tests.synthetic import pepper_image

MODELS = [
    GaussianModel(),
    GaussianModel((60.0, 210.0, 120.0), (30.0, 900.0, 2500.0)),
    GaussianModel((200.0, 40.0, 90.0), (400.0, 100.0, 50.0)),
]


def reference_ll(rgb, mu, var):
    """Eq. 10's log-likelihood per pixel in float64, written out independently of the package."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV_FULL).astype(np.float64)
    hsv[..., 0] = (hsv[..., 0] + 64) % 256  # rotate hue by 90 degrees
    ll = np.zeros(rgb.shape[:2])
    for c in range(3):
        ll = ll + (
            -((hsv[..., c] - mu[c]) ** 2) / (2.0 * var[c]) - 0.5 * math.log(2.0 * math.pi * var[c])
        )
    return ll


def reference_mask(rgb, mu, var, log_tau):
    return reference_ll(rgb, mu, var) > log_tau


images = st.integers(1, 24).flatmap(
    lambda h: st.integers(1, 24).flatmap(
        lambda w: st.binary(min_size=h * w * 3, max_size=h * w * 3).map(
            lambda b: np.frombuffer(b, np.uint8).reshape(h, w, 3)
        )
    )
)


@pytest.mark.slow
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(rgb=images, m=st.sampled_from(MODELS), d=st.floats(0.5, 6.0))
def test_fast_path_equals_float_reference_on_random_images(rgb, m, d):
    log_tau = m.log_tau_at_mahalanobis(d)
    seg = RotatedHsvGaussian(m, log_tau=log_tau)
    assert np.array_equal(seg.segment(rgb).mask, reference_mask(rgb, m.mu, m.var, log_tau))


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), d=st.floats(1.0, 5.0))
def test_fast_path_equals_float_reference_on_synthetic_scenes(seed, d):
    rgb, _ = pepper_image(seed, size=(96, 80))
    m = MODELS[0]
    seg = RotatedHsvGaussian(m, log_tau=m.log_tau_at_mahalanobis(d))
    ref = reference_mask(rgb, m.mu, m.var, seg.log_tau)
    assert np.array_equal(seg.segment(rgb).mask, ref)


@pytest.fixture(scope="module")
def every_colour():
    """A 4096 x 4096 image holding each 24-bit colour once, at index r | g << 8 | b << 16."""
    c = np.arange(1 << 24, dtype=np.uint32)
    return (
        np.stack([c & 255, (c >> 8) & 255, c >> 16], axis=-1)
        .astype(np.uint8)
        .reshape(4096, 4096, 3)
    )


@pytest.mark.slow
@pytest.mark.parametrize(("m", "d"), [(MODELS[0], 3.0), (MODELS[1], 0.7), (MODELS[2], 6.0)])
def test_fast_path_is_exact_on_every_colour(every_colour, m, d):
    """Over all 2^24 colours at once, the hull pass and the two-level table give the
    float reference's mask, also read from a BGR buffer (its own row-number table), and a
    sweep's shares are the reference's counts. The models' red-share bounds are equal
    (7, 7; 0, 0) and not (23, 20: the hull pass tests the lesser on both)."""
    ll = reference_ll(every_colour, m.mu, m.var)
    seg = RotatedHsvGaussian(m, log_tau=m.log_tau_at_mahalanobis(d))
    assert np.array_equal(seg.segment(every_colour).mask, ll > seg.log_tau)
    bgr = np.ascontiguousarray(every_colour[..., ::-1])[..., ::-1]  # RGB, as a BGR buffer
    assert np.array_equal(seg.segment(bgr).mask, ll > seg.log_tau)
    taus = np.linspace(m.log_tau_at_mahalanobis(6), m.log_tau_at_mahalanobis(0.5), 4)
    counts = [np.count_nonzero(ll > t) / ll.size for t in taus]
    assert seg.sweep(every_colour, taus).tolist() == counts
    assert seg.sweep(bgr, taus).tolist() == counts


@pytest.mark.slow
def test_colour_log_likelihood_is_the_numpy_expression_bit_for_bit():
    """The compiled pass that tabulates eq. 10 for all 2^24 colours adds the three
    channel terms in numpy's order: the same float64 bits, colour by colour."""
    from mts_eval.segment.gaussian import _all_colours_features, colour_log_likelihood

    feats = _all_colours_features()
    for m in MODELS[:2]:
        terms = [m.channel_terms(c, np.arange(256, dtype=np.float64)) for c in range(3)]
        want = terms[0][feats[:, 0]] + terms[1][feats[:, 1]] + terms[2][feats[:, 2]]
        assert np.array_equal(colour_log_likelihood(m).view(np.int64), want.view(np.int64))


@pytest.mark.parametrize("log_tau", [math.inf, -math.inf])
def test_a_table_of_no_colour_or_every_colour(log_tau):
    """The decision table at its extremes (a segmenter refuses an infinite threshold;
    its table and its sweep hold both)."""
    from mts_eval.segment.colour_table import decide
    from mts_eval.segment.gaussian import decision_table

    rgb = np.random.default_rng(0).integers(0, 256, (31, 17, 3), np.uint8)
    seg = RotatedHsvGaussian()
    mask8, count = decide(decision_table(seg.model, log_tau), rgb, "test")
    assert count / mask8.size == (0.0 if log_tau > 0 else 1.0)
    assert seg.sweep(rgb, [log_tau]).tolist() == [count / mask8.size]


@settings(max_examples=60, deadline=None)
@given(colours=st.lists(st.integers(0, (1 << 24) - 1), min_size=0, max_size=40))
def test_colour_hull_is_the_least_bounds_holding_every_colour(colours):
    accepted = np.zeros(1 << 24, bool)
    accepted[colours] = True
    c = np.array(colours, np.int64)
    r, g, b = c & 255, (c >> 8) & 255, c >> 16
    if not colours:
        assert colour_hull(accepted).tolist() == [1, 0] * 6 + [0, 0]
        return
    want = [int(f(x)) for x in (r, g, b, r - g, g - b, b - r) for f in (np.min, np.max)]
    for y in (g, b):  # the largest k in 0..31 with 32 (r - y) >= k r wherever r > 0
        ks = [
            k
            for k in range(32)
            if all(32 * (ri - yi) >= k * ri for ri, yi in zip(r, y, strict=True) if ri)
        ]
        want.append(max(ks, default=0))
    assert colour_hull(accepted).tolist() == want


VIEWS = {
    "bgr rotated 180": lambda b: b[::-1, ::-1, ::-1],
    "bgr": lambda b: b[..., ::-1],
    "rotated 180": lambda b: b[::-1, ::-1],
    "rows flipped": lambda b: b[::-1],
    "columns flipped": lambda b: b[:, ::-1],
    "rotated 90": lambda b: np.rot90(b),
    "rgba buffer": lambda b: np.dstack([b, b[..., :1]])[..., :3],
}


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    shape=st.tuples(st.integers(1, 40), st.integers(1, 40)),
    flip=st.sampled_from([(1, 1), (-1, 1), (1, -1), (-1, -1)]),
    value=st.sampled_from([255, 1, 7]),
    wide=st.booleans(),
)
def test_a_masks_centroid_is_its_pixels_mean_position_in_any_view(seed, shape, flip, value, wide):
    """Exactly the mean (x, y) of its non-zero pixels, whatever their value (a 0/1 mask's
    was 1/255 of it), a flipped view's too (summed as its buffer lies, the moments
    flipped in integers), and a mask wider than the compiled sums hold (``wide``)."""
    from unittest import mock

    from mts_eval.segment import base

    rng = np.random.default_rng(seed)
    buf = (rng.random(shape) < rng.random()).astype(np.uint8) * np.uint8(value)
    view = buf[:: flip[0], :: flip[1]]
    ys, xs = np.nonzero(np.ascontiguousarray(view))
    want = None if not xs.size else (xs.sum() / xs.size, ys.sum() / ys.size)
    with mock.patch.object(base, "WIDEST", 0 if wide else base.WIDEST):
        assert base.mask_centroid(view) == want


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), view=st.sampled_from(sorted(VIEWS)))
def test_views_of_a_buffer_segment_as_their_contiguous_copy(seed, view):
    """Importers hand out flipped / channel-reversed views of message buffers."""
    buf, _ = pepper_image(seed, size=(48, 40))
    img = VIEWS[view](buf)
    copy = np.ascontiguousarray(img)
    m = MODELS[0]
    seg = RotatedHsvGaussian(m, log_tau=m.log_tau_at_mahalanobis(3.0))
    got, want = seg.segment(img), seg.segment(copy)
    assert np.array_equal(got.mask8, want.mask8) and got.centroid == want.centroid
    assert np.array_equal(got.mask, reference_mask(copy, m.mu, m.var, seg.log_tau))
    assert seg.sweep(img, [seg.log_tau]).tolist() == [want.p]
    taus = [seg.log_tau - 4, seg.log_tau, seg.log_tau + 4]
    assert np.array_equal(seg.sweep(img, taus), seg.sweep(copy, taus))
    opened = RotatedHsvGaussian(m, log_tau=seg.log_tau, morph=3)  # levels as an image
    assert np.array_equal(opened.sweep(img, taus), opened.sweep(copy, taus))
    assert np.array_equal(opened.segment(img).mask8, opened.segment(copy).mask8)
    assert np.array_equal(contiguous_rgb(img), copy) and contiguous_rgb(img).flags.c_contiguous


def test_tau_and_log_tau_agree():
    rgb, _ = pepper_image(3)
    a = get_segmenter("rotated-hsv-gaussian:tau=1e-9").segment(rgb)
    b = get_segmenter(f"rotated-hsv-gaussian:log_tau={math.log(1e-9)}").segment(rgb)
    assert np.array_equal(a.mask, b.mask) and a.p > 0
    with pytest.raises(MtsError, match="not both"):
        get_segmenter("rotated-hsv-gaussian:tau=1e-9,log_tau=-3")


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 1000), morph=st.sampled_from([0, 3]), largest=st.booleans())
def test_sweep_equals_one_segmentation_per_tau(seed, morph, largest):
    rgb, _ = pepper_image(seed, size=(64, 64))
    m = MODELS[0]
    # 8 thresholds: the decision tables stay in the 8-slot cache across the parameters
    taus = np.linspace(m.log_tau_at_mahalanobis(6), m.log_tau_at_mahalanobis(0.5), 8)
    seg = RotatedHsvGaussian(m, morph=morph, largest=largest)
    swept = seg.sweep(rgb, taus)
    each = [
        RotatedHsvGaussian(m, log_tau=t, morph=morph, largest=largest).segment(rgb).p for t in taus
    ]
    assert swept.tolist() == pytest.approx(each, abs=0)


def test_all_black_image_is_empty_without_warning():
    black = np.zeros((224, 224, 3), np.uint8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for spec in ("rotated-hsv-gaussian", "hsv-threshold"):
            res = get_segmenter(spec).segment(black)
            assert res.p == 0.0 and res.centroid is None and not res.mask.any()
            assert res.largest_blob() is None
        gt = get_segmenter("ground-truth").segment(black, np.zeros((224, 224), np.uint8))
        assert gt.p == 0.0 and gt.centroid is None


@pytest.mark.parametrize("spec", ["rotated-hsv-gaussian", "hsv-threshold"])
@pytest.mark.parametrize(
    "bad",
    [np.zeros((8, 8), np.uint8), np.zeros((8, 8, 3), np.uint16), np.zeros((8, 8, 4), np.uint8)],
)
def test_non_rgb_images_are_refused(spec, bad):
    with pytest.raises(MtsError, match="needs an RGB uint8 HxWx3 image"):
        get_segmenter(spec).segment(bad)


def authors_pipeline(rgb, s_hi=255):
    """The authors' detect_objects, call for call (BGR input there; RGB2HSV here), with
    the mask of the contour they keep, filled; ``s_hi`` caps S in both bands."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    hsv = cv2.GaussianBlur(hsv, (5, 5), 0)
    mask1 = cv2.inRange(hsv, np.array([0, 120, 50]), np.array([12, s_hi, 255]))
    mask2 = cv2.inRange(hsv, np.array([168, 120, 50]), np.array([180, s_hi, 255]))
    mask = cv2.bitwise_or(mask1, mask2)
    erode = cv2.erode(mask, np.ones((5, 5)))
    mask = cv2.dilate(erode, np.ones((5, 5)))
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    filled = np.zeros(mask.shape, np.uint8)
    if not contours:
        return 0.0, None, filled
    cnt = max(contours, key=cv2.contourArea)
    size = cv2.contourArea(cnt)
    if size <= 500:
        return 0.0, None, filled
    M = cv2.moments(cnt)
    cv2.drawContours(filled, [cnt], 0, 255, cv2.FILLED)
    centroid = (M["m10"] / M["m00"], M["m01"] / M["m00"])
    return size / (rgb.shape[0] * rgb.shape[1]), centroid, filled


# an orange red (OpenCV hue about 7, in the band 0-12, its blurred edges beyond 12) and a
# crimson (about 168, on the edge of the band 168-180); S spans 215-240 in both (s_hi
# 234 drops part of each band)
REDS = {"orange-red": (200.0, 60.0, 20.0), "crimson": (200.0, 20.0, 90.0)}


@pytest.mark.parametrize("s_hi", [255, 234])
@pytest.mark.parametrize("red", REDS)
@pytest.mark.parametrize("seed", range(4))
def test_hsv_threshold_equals_authors_opencv_calls(seed, red, s_hi):
    """p, centroid and mask as the authors' calls give them, on images where those calls
    find the target (the test's images of the hue-0 red found nothing: blurring the HSV
    image averages hues across the wrap at 0/180, and every p compared was 0 = 0)."""
    rgb, labels = pepper_image(seed, noise=8.0, red=REDS[red])
    res = get_segmenter(f"hsv-threshold:s_hi={s_hi}").segment(rgb)
    p, centroid, filled = authors_pipeline(rgb, s_hi)
    assert p > 0.5 * np.mean(labels == LABEL_TARGET) or (s_hi < 255 and p > 0)  # found
    assert res.p == p and res.centroid == centroid
    assert np.array_equal(res.mask8, filled)


def test_hsv_threshold_loses_a_red_that_straddles_hue_0_as_the_authors_did():
    """The authors blur the HSV image, so a target whose hues lie on both sides of 0/180
    averages to hues of no band: p = 0 where the Gaussian finds it."""
    rgb, labels = pepper_image(0, noise=8.0, red=(200.0, 22.0, 22.0))
    assert get_segmenter("hsv-threshold").segment(rgb).p == authors_pipeline(rgb)[0] == 0.0
    share = np.mean(labels == LABEL_TARGET)
    assert get_segmenter("rotated-hsv-gaussian").segment(rgb).p > 0.5 * share


def test_hsv_threshold_keeps_a_contour_only_above_min_area():
    """The authors keep the largest contour if its area is above 500 px: one of exactly
    min_area is dropped."""
    rgb = np.full((120, 120, 3), (40, 110, 35), np.uint8)
    rgb[40:70, 30:62] = (200, 60, 20)
    area = get_segmenter("hsv-threshold:min_area=0").segment(rgb).p * rgb[..., 0].size
    assert area > 500
    at = get_segmenter(f"hsv-threshold:min_area={area}").segment(rgb)
    below = get_segmenter(f"hsv-threshold:min_area={area - 0.5}").segment(rgb)
    assert (at.p, at.centroid) == (0.0, None)
    assert below.p * rgb[..., 0].size == area and below.centroid is not None


def test_a_mask_share_is_of_the_whole_image_and_largest_keeps_one_blob():
    """p of a mask is its pixels over width x height (a 40 x 60 image, not 40 x 40), and
    the largest-blob filter keeps the larger of two blobs only."""
    from mts_eval.segment.base import from_mask, keep_largest

    mask = np.zeros((40, 60), np.uint8)
    mask[2:6, 2:8] = 255  # 24 px
    mask[20:30, 30:40] = 255  # 100 px
    assert from_mask(mask).p == 124 / 2400
    kept = keep_largest(mask)
    assert np.count_nonzero(kept) == 100 and kept[25, 35] == 255 and kept[3, 3] == 0
    one = np.where(kept > 0, np.uint8(255), np.uint8(0))
    assert np.array_equal(keep_largest(one), one)


def test_fit_recovers_known_gaussian():
    rng = np.random.default_rng(7)
    mu, sd = np.array([64.0, 200.0, 170.0]), np.array([5.0, 12.0, 15.0])
    feats = np.clip(np.rint(rng.normal(mu, sd, (40_000, 3))), 0, 255).astype(np.uint8)
    hsv = feats.copy()
    hsv[:, 0] -= np.uint8(64)  # undo the rotation, then to RGB
    rgb = cv2.cvtColor(hsv.reshape(200, 200, 3), cv2.COLOR_HSV2RGB_FULL)
    model = fit([rgb], [np.ones((200, 200), bool)])
    assert model.n_pixels == 40_000
    assert np.allclose(model.mu, mu, atol=1.0)
    assert np.allclose(np.sqrt(model.var), sd, rtol=0.1)
    # maximum likelihood: the features' own mean and (population, not sample) variance
    from mts_eval.segment.gaussian import rotated_hsv

    x = rotated_hsv(rgb).reshape(-1, 3).astype(np.float64)
    assert model.mu == tuple(x.mean(axis=0)) and model.var == tuple(x.var(axis=0))


def test_the_default_threshold_is_mahalanobis_distance_3_and_opening_removes_specks():
    """Without tau, a colour is target within Mahalanobis distance 3 of mu. ``morph`` is an
    opening: a lone target pixel is removed, and a one-pixel hole in a blob stays."""
    seg = RotatedHsvGaussian()
    assert seg.log_tau == seg.model.log_tau_at_mahalanobis(3.0)
    opened = RotatedHsvGaussian(morph=3)
    mask = np.zeros((20, 20), np.uint8)
    mask[2, 2] = 255  # a speck
    mask[8:16, 8:16] = 255
    mask[12, 12] = 0  # a hole
    out = opened.postprocess(mask)
    assert out[2, 2] == 0 and out[12, 12] == 0 and out[9, 9] == 255


def test_model_roundtrip_and_spec(tmp_path):
    path = tmp_path / "m.toml"
    MODELS[1].save(path)
    with pytest.raises(MtsError, match="exists"):
        MODELS[1].save(path)
    seg = get_segmenter(f"rotated-hsv-gaussian:model={path},morph=3,largest=true")
    assert seg.model == MODELS[1] and seg.morph == 3 and seg.largest
    # a NaN mean made every likelihood NaN (no pixel a target, p = 0 everywhere): refused,
    # with the file named
    bad = tmp_path / "nan.toml"
    bad.write_text(path.read_text().replace("mu = [60.0", "mu = [nan"))
    with pytest.raises(MtsError, match=r"nan\.toml: Gaussian model needs 3 finite means"):
        get_segmenter(f"rotated-hsv-gaussian:model={bad}")


def test_ground_truth_segmenter_and_batch():
    rgb, labels = pepper_image(1)
    seg = get_segmenter("ground-truth")
    res = segment_batch(seg, [rgb, rgb], [labels, labels])
    assert res[0].p == pytest.approx(np.count_nonzero(labels == LABEL_TARGET) / labels.size)
    with pytest.raises(MtsError, match="no ground-truth labels"):
        seg.segment(rgb)


def _views(rng, n):
    """n images of a capture in every layout a recording hands out: contiguous RGB, a
    BGR buffer's view, a rotated camera's (both axes reversed), a 90-degree turn (copied
    before segmenting), read-only buffers beside writable ones, and two sizes."""
    out = []
    for k in range(n):
        rgb, _ = pepper_image(int(rng.integers(1 << 16)), size=(64 + 8 * (k % 2), 48))
        rgb = rgb if k % 3 else rng.integers(0, 256, rgb.shape, dtype=np.uint8)  # every colour
        kind = k % 5
        if kind == 1:
            rgb = np.ascontiguousarray(rgb[..., ::-1])[..., ::-1]
        elif kind == 2:
            rgb = np.ascontiguousarray(rgb[::-1, ::-1])[::-1, ::-1]
        elif kind == 3:
            rgb = np.ascontiguousarray(rgb.transpose(1, 0, 2)).transpose(1, 0, 2)
        elif kind == 4:
            rgb = np.frombuffer(rgb.tobytes(), np.uint8).reshape(rgb.shape)  # read-only
        out.append(rgb)
    return out


@pytest.mark.parametrize("spec", ["", ",morph=3,largest=true"])
@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 11), threads=st.integers(1, 2))
def test_threads_give_each_image_its_own_mask(spec, seed, n, threads):
    """A capture segmented on several threads at once: each image's mask, p and centroid
    are those of segmenting it alone (a threshold near the scenes' colours)."""
    seg = get_segmenter(f"rotated-hsv-gaussian:log_tau=-14{spec}")
    images = _views(np.random.default_rng(seed), n)
    together = segment_batch(seg, images, threads=threads)
    for rgb, s in zip(images, together, strict=True):
        alone = seg.segment(rgb)
        assert np.array_equal(s.mask8, alone.mask8) and s.p == alone.p
        assert s.centroid == alone.centroid


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 11))
def test_threads_give_each_image_its_own_sweep(seed, n):
    """A capture swept over thresholds on two threads at once: each image's p are those
    of sweeping it alone."""
    seg = get_segmenter("rotated-hsv-gaussian")
    taus = np.linspace(-24.0, -10.0, 7)
    images = _views(np.random.default_rng(seed), n)
    for rgb, p in zip(images, sweep_batch(seg, images, taus, threads=2), strict=True):
        assert np.array_equal(p, seg.sweep(rgb, taus))


def test_threads_load_tbb_where_numba_can_use_it():
    """Where the tbb wheel installs (Linux x86_64) more than one thread really runs:
    TBB loads, and a capture's kernel starts numba's TBB layer."""
    import platform

    import numba

    from mts_eval.segment.threads import parallel_layer, parallel_ready

    if not (platform.system() == "Linux" and platform.machine() == "x86_64"):
        pytest.skip("the tbb wheel is for Linux x86_64")
    assert parallel_layer() is None
    assert parallel_ready(2) or numba.config.NUMBA_NUM_THREADS < 2
    if parallel_ready(2):
        segment_batch(
            get_segmenter("rotated-hsv-gaussian"), _views(np.random.default_rng(0), 3), threads=2
        )
        assert numba.threading_layer() == "tbb"


def test_unknown_segmenter_and_plugin(monkeypatch):
    with pytest.raises(MtsError, match="unknown segmenter 'cnn'"):
        get_segmenter("cnn")
    ep = EntryPoint(
        "always-gt",
        "mts_eval.segment.ground_truth:GroundTruthSegmenter",
        segment_pkg.ENTRY_POINT_GROUP,
    )
    import mts_eval.registry

    def installed(group):  # the plugin installed in the segmenters' entry-point group only
        return [ep] if group == segment_pkg.ENTRY_POINT_GROUP else []

    monkeypatch.setattr(mts_eval.registry, "entry_points", installed)
    assert "always-gt" in segment_pkg.segmenter_names()
    assert get_segmenter("always-gt").spec == "always-gt"


def _with_distractor(seed):
    """A pepper image with a red patch that is not target: false positives to count."""
    rgb, labels = pepper_image(seed, size=(80, 80), noise=20.0)
    rgb[2:12, 2:14] = (185, 30, 35)
    labels[2:12, 2:14] = 0
    return rgb, labels


@pytest.mark.parametrize("post", [{}, {"largest": True}, {"morph": 3}])
def test_evaluate_grid_matches_direct_counts(post):
    pairs = [_with_distractor(s) for s in range(4)]
    m = MODELS[0]
    taus = np.linspace(m.log_tau_at_mahalanobis(5), m.log_tau_at_mahalanobis(1), 5)
    table = evaluate_tau_grid(RotatedHsvGaussian(m, **post), taus, pairs)
    wrong = 0
    for j, t in enumerate(taus):
        tp = fp = fn = 0
        errs = []
        one = RotatedHsvGaussian(m, log_tau=t, **post)
        for rgb, lab in pairs:
            mask, gt = one.segment(rgb).mask, lab == LABEL_TARGET
            tp += np.sum(mask & gt)
            fp += np.sum(mask & ~gt)
            fn += np.sum(~mask & gt)
            errs.append(abs(mask.sum() - gt.sum()) / gt.size)
        wrong += fp > 0 and fn > 0
        assert table["iou"][j] == pytest.approx(tp / (tp + fp + fn))
        assert table["precision"][j] == pytest.approx(tp / (tp + fp))
        assert table["recall"][j] == pytest.approx(tp / (tp + fn))
        assert table["p_error_mean"][j] == pytest.approx(np.mean(errs))
        assert table["p_error_max"][j] == pytest.approx(np.max(errs))
    assert wrong  # some threshold both misses target and takes background


def test_cli_fit_and_eval(tmp_path):
    (tmp_path / "img").mkdir()
    (tmp_path / "mask").mkdir()
    for s in range(3):
        rgb, lab = pepper_image(s, size=(64, 64))
        cv2.imwrite(str(tmp_path / "img" / f"{s}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(tmp_path / "mask" / f"{s}.png"), lab * 255)
    runner = CliRunner()
    args = ["--images", str(tmp_path / "img"), "--masks", str(tmp_path / "mask")]
    res = runner.invoke(main, ["segment", "fit", *args, "--out", str(tmp_path / "m.toml")])
    assert res.exit_code == 0, res.output
    model = GaussianModel.load(tmp_path / "m.toml")
    assert 40 < model.mu[0] < 90  # red, rotated to around 64
    res = runner.invoke(
        main,
        [
            "segment",
            "eval",
            *args,
            "--segmenter",
            f"rotated-hsv-gaussian:model={tmp_path / 'm.toml'}",
            "--tau-grid",
            "-30:-10:5",
            "--out",
            str(tmp_path / "ev"),
        ],
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "ev" / "precision_recall.png").stat().st_size > 1000
    csv = (tmp_path / "ev" / "segment_eval.csv").read_text().splitlines()
    assert csv[0].startswith("tau,log_tau,iou,precision,recall") and len(csv) == 6
    res = runner.invoke(main, ["segment", "eval", *args, "--out", str(tmp_path / "ev")])
    assert res.exit_code == 2 and "exists; use --force" in res.output


def test_fit_takes_jpeg_images_and_refuses_a_jpeg_mask(tmp_path):
    """Images of any common format pair with the lossless mask of their name. Only PNG
    images were read before: a folder of JPEGs beside PNGs was fitted on the PNGs alone,
    unsaid but for the count."""
    img, mask = tmp_path / "img", tmp_path / "mask"
    img.mkdir()
    mask.mkdir()
    for s, suffix in enumerate((".jpg", ".png", ".jpeg")):
        rgb, lab = pepper_image(s, size=(64, 64))
        cv2.imwrite(str(img / f"{s}{suffix}"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(mask / f"{s}.png"), lab * 255)
    (img / "notes.txt").write_text("not an image")
    args = ["segment", "fit", "--images", str(img), "--masks", str(mask), "--out"]
    res = CliRunner().invoke(main, [*args, str(tmp_path / "m.toml")])
    assert res.exit_code == 0 and " of 3 images" in res.output, res.output
    (mask / "0.png").rename(mask / "0.jpg")
    res = CliRunner().invoke(main, [*args, str(tmp_path / "n.toml")])
    assert res.exit_code == 2 and "0.jpg: a .jpg mask is lossy" in res.output, res.output
    assert not (tmp_path / "n.toml").exists()
    (mask / "0.jpg").rename(mask / "0.png")
    (img / "1.png").rename(img / "0.png")
    res = CliRunner().invoke(main, [*args, str(tmp_path / "n.toml")])
    assert res.exit_code == 2 and "two images named 0: 0.jpg, 0.png" in res.output, res.output


@pytest.mark.parametrize("kind", ["8-bit 0/255", "16-bit 0/1", "colour", "colour with alpha"])
def test_a_mask_file_of_any_depth_or_colour_gives_the_same_labels(tmp_path, kind):
    """A mask PNG is target where non-zero. Read as 8-bit grey, a 16-bit label mask of 0
    and 1 was all background (OpenCV scales 16 bits down), and segment fit / eval scored
    against no target, unsaid."""
    from mts_eval.segment.folders import read_labels

    target = np.zeros((6, 7), bool)
    target[1:4, 2:6] = True
    mask = {
        "8-bit 0/255": target.astype(np.uint8) * 255,
        "16-bit 0/1": target.astype(np.uint16),
        "colour": np.dstack([np.zeros_like(target), np.zeros_like(target), target]).astype(np.uint8)
        * 200,
        "colour with alpha": np.dstack(
            [target * 9, target * 0, target * 0, target * 0 + 255]
        ).astype(np.uint8),
    }[kind]
    cv2.imwrite(str(tmp_path / "m.png"), mask)
    assert np.array_equal(read_labels(tmp_path / "m.png") == LABEL_TARGET, target)


@settings(max_examples=50, deadline=None)
@given(
    st.floats(0.0, 6.0),
    st.tuples(*[st.floats(-1.0, 1.0)] * 3).filter(lambda u: math.hypot(*u) > 1e-3),
)
def test_log_tau_at_a_mahalanobis_distance_is_the_likelihood_there(d, u):
    """Eq. 10's log-likelihood of a feature at Mahalanobis distance d from mu is
    ``log_tau_at_mahalanobis(d)`` (the default threshold, d = 3, is that contour)."""
    model = GaussianModel()
    n = math.hypot(*u)
    x = [m + d * c / n * math.sqrt(v) for m, c, v in zip(model.mu, u, model.var, strict=True)]
    total = sum(float(model.channel_terms(c, np.array(x[c]))) for c in range(3))
    assert total == pytest.approx(model.log_tau_at_mahalanobis(d), abs=1e-9)


def test_labelled_images_count_only_the_trials_that_gave_some(tmp_path):
    """Of a labelled and an unlabelled recording, one trial gave images (9 cameras x 2
    steps) and the other's 18 camera images are counted as unlabelled."""
    from mts_eval.geometry import get_geometry
    from mts_eval.importers import expand_inputs, get_rig
    from mts_eval.importers.labelled import LabelledCount, labelled_images
    from mts_eval.sim.recorder import write_trial
    from tests.trials import make_trial

    rig, geom = get_rig("harvey-2019"), get_geometry("harvey-2019")
    for name, labels in (("with", True), ("without", False)):
        write_trial(tmp_path / f"{name}.bag", "ros1", make_trial(2, labels=labels), rig, geom, {})
    count = LabelledCount()
    inputs = expand_inputs([str(tmp_path / "with.bag"), str(tmp_path / "without.bag")])
    pairs = list(labelled_images(inputs, rig, count))
    assert (len(pairs), count.images, count.trials, count.unlabelled) == (18, 18, 1, 18)


@pytest.mark.parametrize(
    ("spec", "said"),
    [
        ("rotated-hsv-gaussian:log_tau=nan", "log_tau must be a finite number, got nan"),
        ("rotated-hsv-gaussian:log_tau=-inf", "log_tau must be a finite number"),
        ("rotated-hsv-gaussian:tau=inf", "tau must be a finite number"),
        ("rotated-hsv-gaussian:tau=abc", "tau must be a finite number, got 'abc'"),
        ("rotated-hsv-gaussian:morph=-1", "morph must be a whole number >= 0, got -1"),
        ("rotated-hsv-gaussian:morph=2.5", "morph must be a whole number >= 0, got 2.5"),
        ("rotated-hsv-gaussian:largest=maybe", "largest must be true or false"),
        ("rotated-hsv-gaussian:morph=true", "morph must be a whole number >= 0, got True"),
        ("hsv-threshold:h_lo=-5", "h_lo must be a whole number from 0 to 180, got -5"),
        ("hsv-threshold:h_hi=181", "h_hi must be a whole number from 0 to 180"),
        ("hsv-threshold:s_lo=300", "s_lo must be a whole number from 0 to 255"),
        ("hsv-threshold:v_hi=1.5", "v_hi must be a whole number from 0 to 255, got 1.5"),
        ("hsv-threshold:s_lo=200,s_hi=100", "s_lo 200 is above s_hi 100"),
        ("hsv-threshold:h_lo=13", "h_lo 13 is above h_hi 12"),
        ("hsv-threshold:min_area=nan", "min_area must be a finite number >= 0, got nan"),
        ("hsv-threshold:min_area=-1", "min_area must be a finite number >= 0"),
        ("hsv-threshold:blur=4", "blur must be odd, got 4"),
        ("hsv-threshold:blur=0", "blur must be a whole number >= 1"),
        ("hsv-threshold:kernel=0", "kernel must be a whole number >= 1, got 0"),
    ],
)
def test_a_segmenter_parameter_out_of_its_range_is_one_error_line(spec, said):
    """Unchecked, ``log_tau=nan`` scored every image p = 0, ``kernel=0`` opened with
    OpenCV's default 3 x 3 kernel instead, ``s_lo=1.5`` was truncated to 1, and
    ``h_lo=-5`` or ``blur=4`` ended the command with a traceback."""
    with pytest.raises(MtsError, match=f"^{spec}: {said}"):
        get_segmenter(spec)


def test_a_bad_segmenter_parameter_stops_a_replay_before_any_trial(tmp_path):
    res = CliRunner().invoke(
        main, ["replay", str(tmp_path), "--segmenter", "hsv-threshold:blur=4", "--out", "o"]
    )
    assert res.exit_code == 2 and "Traceback" not in res.output
    assert (
        res.output.strip().splitlines()[-1]
        == "error: hsv-threshold:blur=4: blur must be odd, got 4"
    )


def test_whole_and_finite_parameters_read_as_given():
    """The defaults and whole numbers written as 5.0 give the segmenter they did."""
    from mts_eval.segment.hsv_threshold import HsvThreshold

    assert get_segmenter("hsv-threshold:blur=3.0,kernel=5").blur == 3
    seg = HsvThreshold()
    assert (seg.lower1.tolist(), seg.upper1.tolist()) == ([0, 120, 50], [12, 255, 255])
    assert (seg.lower2.tolist(), seg.upper2.tolist()) == ([168, 120, 50], [180, 255, 255])
    gauss = get_segmenter("rotated-hsv-gaussian:log_tau=-20,morph=3,largest=yes")
    assert (gauss.log_tau, gauss.morph, gauss.largest) == (-20.0, 3, True)
    for word, value in (("true", True), ("on", True), ("1", True), ("false", False)):
        assert get_segmenter(f"rotated-hsv-gaussian:largest={word}").largest is value
    for word in ("no", "off", "0", "False"):  # bool("no") was True
        assert get_segmenter(f"rotated-hsv-gaussian:largest={word}").largest is False
