"""Gradient estimation (eqs. 3-8): exact on linear fields, first-order on quadratic ones."""

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mts_eval.geometry import GEOMETRIES, ArrayGeometry, get_geometry
from mts_eval.method import estimate_gradient, least_squares_gradient, relative_differences
from mts_eval.method.gradient import directions

PRESETS = [
    "harvey-2019",
    "pyrep-grid",
    "pyrep-grid:a=0.05,z=0.01",
    "sphere:r=0.06",
    "sphere:r=0.09",
    "sphere:r=0.12,polar=45",
]
coef = st.floats(-1e3, 1e3, allow_nan=False)


def test_presets_cover_registry():
    assert {p.split(":")[0] for p in PRESETS} == set(GEOMETRIES)


@pytest.mark.parametrize("spec", PRESETS)
@settings(max_examples=50, deadline=None)
@given(a=st.tuples(coef, coef, coef), b=coef, scale=st.floats(0.1, 5))
def test_linear_field_gives_exact_gradient(spec, a, b, scale):
    geom = get_geometry(spec).scaled(scale)
    a = np.array(a)
    f = geom.offsets @ a + b
    est = estimate_gradient(geom.offsets, geom.ref_index, p=f, form="paper")
    assert np.allclose(est.grad_f, a, rtol=0, atol=1e-9 * max(1.0, np.abs(a).max()))
    assert est.residual < 1e-9 * max(1.0, np.abs(a).max())


@pytest.mark.parametrize("spec", PRESETS)
@settings(max_examples=30, deadline=None)
@given(
    a=st.tuples(coef, coef, coef),
    q=st.lists(st.floats(-50, 50), min_size=6, max_size=6),
    s=st.floats(0.05, 0.9),
)
def test_quadratic_field_error_shrinks_linearly_with_scale(spec, a, q, s):
    geom = get_geometry(spec)
    a = np.array(a)
    Q = np.zeros((3, 3))
    Q[np.triu_indices(3)] = q
    Q = Q + Q.T

    def grad_error(g: ArrayGeometry) -> float:
        f = g.offsets @ a + 0.5 * np.einsum("ij,jk,ik->i", g.offsets, Q, g.offsets)
        return float(np.linalg.norm(estimate_gradient(g.offsets, g.ref_index, f).grad_f - a))

    e1, es = grad_error(geom), grad_error(geom.scaled(s))
    # forward differences have error h/2 u^T Q u: exactly linear in the array's scale
    assert es == pytest.approx(s * e1, rel=1e-6, abs=1e-9)


def _axis_geometry():
    d = 0.02
    offs = [[d, 0, 0], [-d, 0, 0], [0, d, 0], [0, -d, 0], [0, 0, d], [0, 0, -d], [0, 0, 0]]
    return ArrayGeometry("axes", np.array(offs, float), 6)


def test_relative_form_hand_example():
    g = _axis_geometry()
    p = [0.3, 0.1, 0.2, 0.0, 0.25, 0.15, 0.2]  # -y camera saw nothing
    est = estimate_gradient(g.offsets, g.ref_index, p, form="relative")
    # delta = [0.5, -0.5, 0, 0(no detection), 0.25, -0.25]; d = delta / 0.02;
    # U^T U = 2 I so grad = U^T d / 2 = [25, 0, 12.5]
    assert np.allclose(est.differences, [25, -25, 0, 0, 12.5, -12.5])
    assert np.allclose(est.grad_f, [25.0, 0.0, 12.5], atol=1e-12)
    assert est.residual == pytest.approx(0.0, abs=1e-12)


def test_relative_form_manipulability_term():
    g = _axis_geometry()
    p = [0.2] * 7
    m = [0.11, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]
    est = estimate_gradient(g.offsets, g.ref_index, p, m=m, w1=0.8, w2=0.2, form="relative")
    # only +x differs: delta = 0.2 * 0.1 = 0.02 -> d = 1.0 -> grad_x = 1.0 / 2
    assert np.allclose(est.grad_f, [0.5, 0, 0], atol=1e-12)


@pytest.mark.parametrize("spec", PRESETS)
def test_zero_p_ref_gives_zero_differences_without_warning(spec):
    g = get_geometry(spec)
    p = np.full(g.n_cameras, 0.3)
    p[g.ref_index] = 0.0
    _, h, others = directions(g.offsets, g.ref_index)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d = relative_differences(p, g.ref_index, h, others)
        est = estimate_gradient(g.offsets, g.ref_index, p, form="relative")
    assert np.array_equal(d, np.zeros(g.n_cameras - 1))
    assert np.array_equal(est.grad_f, np.zeros(3))


def test_batch_form_matches_single():
    g = get_geometry("harvey-2019")
    rng = np.random.default_rng(0)
    D = rng.normal(size=(7, g.n_cameras - 1))
    batch = least_squares_gradient(g.U, D)
    for k in range(7):
        single = least_squares_gradient(g.U, D[k])
        assert np.allclose(batch.grad_f[k], single.grad_f, atol=1e-12)
        assert batch.residual[k] == pytest.approx(single.residual)


def test_unknown_form_is_refused():
    g = get_geometry("harvey-2019")
    with pytest.raises(ValueError, match="gradient form"):
        estimate_gradient(g.offsets, g.ref_index, np.zeros(9), form="central")  # type: ignore[arg-type]
