"""Geometry presets, TOML files, refusal of degenerate arrays, and the CLI."""

import json
import re

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from mts_eval.cli import main
from mts_eval.errors import MtsError
from mts_eval.geometry import ArrayGeometry, get_geometry
from mts_eval.method.gradient import estimate_gradient


def test_harvey_matches_rig_table():
    g = get_geometry("harvey-2019")
    assert g.ref_index == 4
    assert g.offsets[0].tolist() == [0.027, 0.027, 0.030]
    assert g.offsets[5].tolist() == [0.0, -0.027, 0.015]
    assert g.offsets[8].tolist() == [-0.027, -0.027, 0.030]
    norms = np.linalg.norm(g.offsets, axis=1)
    assert norms[[1, 3, 5, 7]] == pytest.approx(0.0309, abs=5e-5)
    assert norms[[0, 2, 6, 8]] == pytest.approx(0.0486, abs=5e-5)


def test_pyrep_numbering():
    g = get_geometry("pyrep-grid:a=0.03,z=0.04")
    assert g.offsets[0].tolist() == [-0.03, 0.03, 0.04]
    assert g.offsets[2].tolist() == [0.03, 0.03, 0.04]
    assert g.offsets[6].tolist() == [-0.03, -0.03, 0.04]
    assert g.offsets[8].tolist() == [0.03, -0.03, 0.04]
    assert g.offsets[1].tolist() == [0.0, 0.03, 0.02]


@pytest.mark.parametrize("r", [0.06, 0.09, 0.12])
def test_sphere_radius(r):
    g = get_geometry(f"sphere:r={r}")
    others = np.delete(g.offsets, g.ref_index, axis=0)
    assert np.linalg.norm(others, axis=1) == pytest.approx(np.full(8, r))


@pytest.mark.parametrize(
    "offsets, message",
    [
        ([[0.01, 0, 0], [0.02, 0, 0], [0, 0.01, 0], [0, 0, 0]], "span only 2-D"),
        ([[0.01, 0, 0], [-0.01, 0, 0], [0.03, 0, 0], [0, 0, 0]], "span only 1-D"),
        ([[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01], [0.0, 0, 0]], "sit on the reference"),
        ([[30.0, 0, 0], [0, 30, 0], [0, 0, 15], [0, 0, 0]], "30 m from the reference; offsets are"),
        ([[1.5, 0, 0], [0, 0.03, 0], [0, 0, 0.03], [0, 0, 0]], "1.5 m from the reference"),
        ([[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0]], r"n x 3 with n >= 4, got \(3, 3\)"),
        ([[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01], [0.005, 0, 0]], r"must be \(0, 0, 0\)"),
    ],
)
def test_degenerate_geometry_refused(offsets, message):
    offsets = np.array(offsets, float)
    if message == "sit on the reference":
        offsets = np.vstack([offsets, [0, 0, 0]])
    with pytest.raises(MtsError, match=message):
        ArrayGeometry("bad", offsets, len(offsets) - 1)


def test_flat_sphere_refused_and_bad_specs():
    with pytest.raises(MtsError, match="span only 2-D"):
        get_geometry("sphere:polar=90")  # all cameras in the reference camera's plane
    with pytest.raises(MtsError, match="span only 1-D"):
        get_geometry("sphere:polar=0")  # all cameras on the optical axis
    with pytest.raises(MtsError, match="unknown geometry"):
        get_geometry("hexagon")
    with pytest.raises(MtsError, match="unknown parameter"):
        get_geometry("sphere:radius=1")
    with pytest.raises(MtsError, match="not a number"):
        get_geometry("sphere:r=big")
    # a sign slip would mirror the array, and every gradient with it: refused
    for spec in ("sphere:r=-0.06", "sphere:r=0", "sphere:polar=-30", "sphere:polar=120"):
        with pytest.raises(MtsError, match=r"r must be > 0 \(metres\) and polar in 0\.\.90"):
            get_geometry(spec)
    for spec in ("pyrep-grid:a=-0.03", "pyrep-grid:z=-0.03"):
        with pytest.raises(MtsError, match="a must be > 0 and z >= 0"):
            get_geometry(spec)


def test_toml_geometry(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(
        'name = "mine"\nreference_index = 0\nimage_size = [640, 480]\nfov_deg = [60, 45]\n'
        "offsets = [[0,0,0],[0.02,0,0],[0,0.02,0],[0,0,0.02]]\n"
    )
    g = get_geometry(str(path))
    assert g.name == "mine" and g.image_size == (640, 480)
    assert g.condition_number == pytest.approx(1.0)
    path.write_text("reference_index = 0\n")
    with pytest.raises(MtsError, match=r"mine\.toml: no offsets, image_size, fov_deg \("):
        get_geometry(str(path))
    # the field of view and image size are the file's to give: no default goes unsaid
    path.write_text(
        "reference_index = 0\nimage_size = [640, 480]\n"
        "offsets = [[0,0,0],[0.02,0,0],[0,0.02,0],[0,0,0.02]]\n"
    )
    with pytest.raises(MtsError, match=r"mine\.toml: no fov_deg \("):
        get_geometry(str(path))
    path.write_text(path.read_text() + "fov_deg = [0, 45]\n")
    with pytest.raises(MtsError, match=r"fov_deg must lie in \(0, 180\)"):
        get_geometry(str(path))
    # a field of view in radians (1.09 for 62.2 degrees): refused, not read as degrees
    path.write_text(path.read_text().replace("fov_deg = [0, 45]", "fov_deg = [1.09, 0.85]"))
    with pytest.raises(MtsError, match=r"under 5 degrees: degrees, not radians"):
        get_geometry(str(path))
    # a misspelt or unknown key is refused (it was left unread), and so is a fractional
    # index or size (int() cut reference_index = 4.6 to 4)
    good = path.read_text().replace("fov_deg = [1.09, 0.85]", "fov_deg = [60, 45]")
    for edit, said in (
        (("fov_deg", "fov"), "unknown key 'fov'; did you mean 'fov_deg'?"),
        (("reference_index = 0", "reference_index = 0\nplanar = true"), "unknown key 'planar'"),
        (("reference_index = 0", "reference_index = 0.6"), "must be whole numbers, got 0.6"),
        (("[640, 480]", "[640.5, 480]"), "must be whole numbers, got 0 and [640.5, 480]"),
        (("[640, 480]", "640"), "must be whole numbers, got 0 and 640"),
    ):
        path.write_text(good.replace(*edit))
        with pytest.raises(MtsError, match=re.escape(said)):
            get_geometry(str(path))


def test_cli_list_and_show():
    runner = CliRunner()
    res = runner.invoke(main, ["geometry", "list"])
    assert res.exit_code == 0
    assert "harvey-2019" in res.output and "sphere:r=0.09,polar=30" in res.output
    res = runner.invoke(main, ["geometry", "show", "harvey-2019", "--json"])
    doc = json.loads(res.output)
    assert doc["reference_index"] == 4 and len(doc["cameras"]) == 9
    assert doc["cameras"][0]["norm"] == pytest.approx(np.sqrt(2 * 0.027**2 + 0.03**2))
    assert doc["condition_number"] == pytest.approx(np.linalg.cond(get_geometry("harvey-2019").U))
    res = runner.invoke(main, ["geometry", "show", "sphere:r=0.06"])
    assert res.exit_code == 0 and "condition number of U" in res.output


def test_cli_degenerate_geometry_is_one_line():
    res = CliRunner().invoke(main, ["geometry", "show", "sphere:polar=90"])
    assert res.exit_code == 2
    assert res.output.strip().splitlines() == [
        "error: geometry 'sphere': camera directions span only 2-D; the gradient needs 3-D"
    ]


SUBSET_SPECS = [
    "harvey-2019:cameras=plus",
    "harvey-2019:cameras=corners",
    "harvey-2019:cameras=1,3,4,5,7",
    "sphere:r=0.06,cameras=plus",
    "pyrep-grid:cameras=0,2,4,7",
    "harvey-2019:cameras=row,planar=true",
]


@pytest.mark.parametrize("spec", SUBSET_SPECS)
def test_a_subset_spec_round_trips(spec):
    g = get_geometry(spec)
    again = get_geometry(g.spec)
    assert again.cameras == g.cameras and again.planar == g.planar
    assert np.array_equal(again.offsets, g.offsets) and g.n_cameras == 9
    assert set(g.others) == set(g.used) - {g.ref_index}


def test_named_subsets():
    assert get_geometry("harvey-2019:cameras=plus").used == (1, 3, 4, 5, 7)
    assert get_geometry("harvey-2019:cameras=corners").used == (0, 2, 4, 6, 8)
    assert get_geometry("harvey-2019:cameras=column,planar=true").used == (1, 4, 7)
    assert get_geometry("harvey-2019:cameras=all").cameras is None  # the whole array
    base = get_geometry("sphere:r=0.12")
    assert get_geometry("cameras=plus", base).spec == "sphere:r=0.12,polar=30,cameras=plus"


@pytest.mark.parametrize(
    "spec, message",
    [
        ("harvey-2019:cameras=row", "span only 2-D; the gradient needs 3-D (cameras=...,planar"),
        ("harvey-2019:cameras=0,1,2", "must hold the reference camera 4"),
        ("harvey-2019:cameras=4,12", "must hold the reference camera 4 and others among 0..8"),
        ("harvey-2019:cameras=star", "a subset name"),
        ("harvey-2019:planar=true", "planar=true applies to a camera subset"),
        ("cameras=plus", "a camera subset of which array"),
    ],
)
def test_bad_subsets_are_one_line(spec, message):
    with pytest.raises(MtsError, match=re.escape(message)):
        get_geometry(spec)


@settings(max_examples=40, deadline=None)
@given(
    g=st.lists(st.floats(-50, 50), min_size=3, max_size=3),
    c=st.floats(0.05, 0.5),
    spec=st.sampled_from(SUBSET_SPECS),
)
def test_a_subset_gives_the_exact_gradient_of_a_linear_field(g, c, spec):
    """p linear in the camera offset: every subset spanning 3-D gives the exact gradient
    (eq. 8 on its own cameras); a planar one gives the gradient's projection on its plane."""
    geom = get_geometry(spec)
    grad = np.array(g)
    p = c + geom.offsets @ grad
    est = estimate_gradient(geom.offsets, geom.ref_index, p, use=geom.cameras).grad_f
    if geom.planar:
        U = geom.U
        want = U.T @ np.linalg.lstsq(U @ U.T, U @ grad, rcond=None)[0]  # projection on span
        assert np.allclose(est, want, atol=1e-9)
        assert abs(np.cross(U[0], U[1]) @ est) < 1e-9  # nothing across the plane
    else:
        assert np.allclose(est, grad, atol=1e-9 * max(1, np.abs(grad).max()))


def test_focal_length_puts_the_image_edge_at_half_the_field_of_view():
    """One pinhole model for the renderer, the naive baseline's back-projection and Rerun:
    the ray through the image's edge is at half the field of view."""
    import math

    from mts_eval.geometry import focal_lengths, get_geometry

    g = get_geometry("harvey-2019")
    fx, fy = g.focal_px
    (w, h), (fov_x, fov_y) = g.image_size, g.fov_deg
    assert math.degrees(math.atan((w / 2) / fx)) == pytest.approx(fov_x / 2, abs=1e-12)
    assert math.degrees(math.atan((h / 2) / fy)) == pytest.approx(fov_y / 2, abs=1e-12)
    assert focal_lengths((224, 100), (90.0, 90.0)) == pytest.approx((112.0, 50.0), abs=1e-12)


@settings(max_examples=50, deadline=None)
@given(r=st.floats(0.01, 0.2), polar=st.floats(5.0, 80.0))
def test_a_spec_names_its_array_exactly(r, polar):
    """The spec (the trials' 'array' label, what a sweep over geometries parses back) reads
    back to the same array: 6 significant digits made r = 0.0612345678 into 0.0612346."""
    g = get_geometry(f"sphere:r={r!r},polar={polar!r}")
    again = get_geometry(g.spec)
    assert again.params == g.params and np.array_equal(again.offsets, g.offsets)
    assert get_geometry("sphere:r=0.06,polar=30").spec == "sphere:r=0.06,polar=30"
