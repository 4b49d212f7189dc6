"""Rerun recordings read back with Rerun's own reader."""

from collections import defaultdict

import pytest
import rerun.chunk as rc
from click.testing import CliRunner

from mts_eval.cli import main
from mts_eval.geometry import get_geometry
from mts_eval.importers import expand_inputs, get_rig, open_trial
from mts_eval.report.rerun_view import physical_order


@pytest.fixture(scope="module")
def one_trial(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "ds"
    res = CliRunner().invoke(
        main,
        [
            "simulate",
            str(out),
            "--grid",
            "real",
            "--trials",
            "1",
            "--method",
            "3dmts",
            "--seed",
            "11",
        ],
    )
    assert res.exit_code == 0, res.output
    (inp,) = expand_inputs([str(out)])
    return inp


def read_rrd(path):
    reader = rc.RrdReader(str(path))
    rows = defaultdict(list)  # entity -> (step, capture_time ns)
    widths = {}
    for chunk in reader.stream():
        if chunk.is_static:
            rows[chunk.entity_path] += []
            continue
        rb = chunk.to_record_batch()
        names = rb.schema.names
        steps = rb.column(names.index("step")).to_pylist() if "step" in names else []
        stamps = (
            rb.column(names.index("capture_time")).cast("int64").to_pylist()
            if "capture_time" in names
            else [None] * len(steps)
        )
        rows[chunk.entity_path] += list(zip(steps, stamps, strict=True))
        if "Image:format" in names:
            fmt = rb.column(names.index("Image:format")).to_pylist()[0][0]
            widths[chunk.entity_path] = (fmt["width"], fmt["height"])
    return reader, rows, widths


def test_view_rrd_contents(one_trial, tmp_path):
    out = tmp_path / "t.rrd"
    res = CliRunner().invoke(
        main, ["view", str(one_trial.path), "--segmenter", "ground-truth", "--save", str(out)]
    )
    assert res.exit_code == 0, res.output
    trial = open_trial(one_trial.path, get_rig("harvey-2019"), one_trial.overrides).load()
    reader, rows, widths = read_rrd(out)
    assert len(reader.blueprints()) == 1
    assert reader.recordings()[0].recording_id == trial.trial_id
    expected = [(s.index, s.t_ns) for s in trial.steps]
    for i in range(9):
        for kind in ("image", "segmentation"):
            entity = f"/world/array/cam_{i}/{kind}"
            assert sorted(rows[entity]) == expected  # one row per step, ns exact
        assert widths[f"/world/array/cam_{i}/image"] == (224, 224)
        assert f"/world/array/cam_{i}" in rows  # Transform3D + Pinhole (static)
    for entity in (
        "/world/array",
        "/world/trajectory",
        "/world/gradient",
        "/plots/f_ref",
        "/plots/p_ref",
        "/plots/grad_norm",
    ):
        assert [s for s, _ in sorted(rows[entity])] == [k for k, _ in expected], entity
    assert "/world/scene/target" in rows and "/world/scene/leaf_0" in rows


def test_physical_layout_of_harvey_array():
    # seen from behind with x right and y down: top row y = -a holds cameras 8, 5, 2
    assert physical_order(get_geometry("harvey-2019")) == [8, 5, 2, 7, 4, 1, 6, 3, 0]
    assert physical_order(get_geometry("pyrep-grid"))[:3] == [6, 7, 8]


def test_view_needs_a_target(one_trial):
    res = CliRunner().invoke(main, ["view", str(one_trial.path)])
    assert res.exit_code == 2 and "--save" in res.output


def test_view_serve_and_spawn_call_the_viewer(one_trial, tmp_path, monkeypatch):
    import mts_eval.cli as cli

    calls = []
    monkeypatch.setattr(cli.subprocess, "call", lambda cmd: calls.append(("call", cmd)))
    monkeypatch.setattr(cli.subprocess, "Popen", lambda cmd: calls.append(("popen", cmd)))
    res = CliRunner().invoke(
        main,
        [
            "view",
            str(one_trial.path),
            "--segmenter",
            "ground-truth",
            "--serve",
            "--spawn",
            "--save",
            str(tmp_path / "v"),
        ],
    )
    assert res.exit_code == 0, res.output
    (kind1, spawned), (kind2, served) = calls
    assert (kind1, kind2) == ("popen", "call") and served[1] == "--serve-web"
    assert spawned[0].endswith("rerun") and spawned[1].endswith(".rrd")
    assert served[2:] == spawned[1:]
