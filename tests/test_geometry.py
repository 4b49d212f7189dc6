"""Geometry presets, TOML files, refusal of degenerate arrays, and the CLI."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from mts_eval.cli import main
from mts_eval.errors import MtsError
from mts_eval.geometry import ArrayGeometry, get_geometry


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


def test_toml_geometry(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(
        'name = "mine"\nreference_index = 0\nimage_size = [640, 480]\n'
        "offsets = [[0,0,0],[0.02,0,0],[0,0.02,0],[0,0,0.02]]\n"
    )
    g = get_geometry(str(path))
    assert g.name == "mine" and g.image_size == (640, 480)
    assert g.condition_number == pytest.approx(1.0)
    path.write_text("reference_index = 0\n")
    with pytest.raises(MtsError, match=r"mine\.toml: KeyError"):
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
