"""Rerun recordings read back with Rerun's own reader."""

import os
import signal
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest
import rerun.chunk as rc
from click.testing import CliRunner

from mts_eval.cli import main
from mts_eval.fileio import code_digest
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
    widths = {}  # raw images: (width, height); JPEG ones: their media type
    for chunk in reader.stream():
        rb = chunk.to_record_batch()
        names = rb.schema.names
        if chunk.is_static:
            rows[chunk.entity_path] += []
            if chunk.entity_path == "/__properties/trial":
                widths["properties"] = {n: rb.column(names.index(n)).to_pylist()[0] for n in names}
            if "Pinhole:resolution" in names:  # a camera's pinhole: (width, height)
                res = rb.column(names.index("Pinhole:resolution")).to_pylist()[0][0]
                widths[chunk.entity_path + ":pinhole"] = tuple(res)
            continue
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
        if "EncodedImage:media_type" in names:
            widths[chunk.entity_path] = rb.column(
                names.index("EncodedImage:media_type")
            ).to_pylist()[0][0]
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
        assert widths[f"/world/array/cam_{i}/image"] == "image/jpeg"  # the default
        assert sorted(rows[f"/plots/p/cam_{i}"]) == expected  # each camera's p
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
    assert "/plots/m_ref" not in rows  # w2 = 0: m is not weighted, so not plotted
    assert "/plots/p_ref_measured" not in rows  # p_ref is the measurement itself
    props = widths["properties"]
    res = CliRunner().invoke(
        main,
        [
            "replay",
            str(one_trial.path),
            "--segmenter",
            "ground-truth",
            "--out",
            str(tmp_path / "r"),
        ],
    )
    replayed = pd.read_csv(tmp_path / "r" / "trials.csv").iloc[0]
    assert props["method"][0] == "3dmts" and props["stop_reason"][0] == replayed["stop_reason"]
    assert props["delta_area_pct"][0] == pytest.approx(replayed["delta_area_pct"])
    assert props["setting_segmenter"][0] == "ground-truth"
    assert props["mts_eval_code"][0] == code_digest()  # which code made the .rrd
    assert "theta" in props
    raw = tmp_path / "raw.rrd"
    res = CliRunner().invoke(
        main,
        [
            "view",
            str(one_trial.path),
            "--segmenter",
            "ground-truth",
            "--raw-images",
            "--save",
            str(raw),
        ],
    )
    assert res.exit_code == 0, res.output
    assert read_rrd(raw)[2]["/world/array/cam_0/image"] == (224, 224)
    assert out.stat().st_size < raw.stat().st_size / 5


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
    assert served[2:6] == ["--bind", "127.0.0.1", "--web-viewer-port", "9090"]
    assert served[6:] == spawned[1:]
    # .rrd files written before open as they are; a temporary folder is removed after
    rrd = sorted((tmp_path / "v").glob("*.rrd"))
    calls.clear()
    res = CliRunner().invoke(main, ["view", *map(str, rrd), "--serve", "--bind", "0.0.0.0"])
    assert res.exit_code == 0, res.output
    assert calls[0][1][1:5] == ["--serve-web", "--bind", "0.0.0.0", "--web-viewer-port"]
    assert calls[0][1][6:] == [str(p) for p in rrd]
    calls.clear()
    res = CliRunner().invoke(
        main, ["view", str(one_trial.path), "--segmenter", "ground-truth", "--serve"]
    )
    assert res.exit_code == 0, res.output
    served_file = Path(calls[0][1][-1])
    assert served_file.suffix == ".rrd" and not served_file.parent.exists()


def test_a_property_empty_in_one_trial_is_kept_in_the_next(tmp_path):
    """Rerun fixes a property's type at its first use in a process: 'notes' missing (NaN,
    as read from a CSV) in the first trial and text in the second was dropped from the
    second .rrd with only a RerunWarning. Each property now keeps one type."""
    from mts_eval.report.rerun_view import save_rrd

    geometry = get_geometry("harvey-2019")
    first = {"notes": float("nan"), "delta_area_pct": 1, "assumed": ""}
    second = {"notes": "censored: the rule did not stop", "delta_area_pct": float("nan")}
    second["assumed"] = "eps 1.5"
    for name, props in (("a", first), ("b", second)):
        save_rrd(tmp_path / f"{name}.rrd", f"t-{name}", [], geometry, None, {}, props)
    a = read_rrd(tmp_path / "a.rrd")[2]["properties"]
    b = read_rrd(tmp_path / "b.rrd")[2]["properties"]
    assert a["notes"] == ["-"] and a["delta_area_pct"] == [1.0]
    assert b["notes"] == ["censored: the rule did not stop"] and b["assumed"] == ["eps 1.5"]
    assert a["assumed"] == ["-"]
    assert b["delta_area_pct"][0] != b["delta_area_pct"][0]  # NaN, as a number


def test_the_pinholes_are_the_images_size(tmp_path):
    """The cameras' pinholes took the geometry's 224x224 whatever the images were, so a
    64x48 recording's images sat on pinholes of another size in the 3-D view."""
    from mts_eval.sim.recorder import write_trial
    from tests.trials import make_trial

    rig = get_rig("harvey-2019")
    bag = write_trial(
        tmp_path / "t.bag",
        "ros1",
        make_trial(2, size=(64, 48)),
        rig,
        get_geometry(rig.geometry),
        {},
    )
    res = CliRunner().invoke(main, ["view", str(bag), "--save", str(tmp_path / "t.rrd")])
    assert res.exit_code == 0, res.output
    widths = read_rrd(tmp_path / "t.rrd")[2]
    assert {widths[f"/world/array/cam_{i}:pinhole"] for i in range(9)} == {(64.0, 48.0)}


def _rrd_contents(folder):
    """Each .rrd of a folder read back: its entities' (step, time) rows, image kinds and
    recording properties (NaN as text, so that equal files compare equal; without the
    row id Rerun draws at random for each row)."""
    out = {}
    for f in sorted(folder.glob("*.rrd")):
        _, rows, widths = read_rrd(f)
        props = widths.pop("properties")
        props = {
            k: [repr(x) if x != x else x for x in v]
            for k, v in props.items()
            if k != "rerun.controls.RowId"
        }
        out[f.name] = ({k: sorted(v) for k, v in rows.items()}, widths, props)
    return out


def test_rrds_written_on_two_processes_are_those_written_on_one(small_dataset, tmp_path):
    """view --save on --jobs 2 writes each trial's .rrd in a worker process, holding what
    one process writes: every entity's rows, the images and the recording properties."""
    args = ["view", str(small_dataset), "--segmenter", "logged", "--save"]
    for jobs in ("1", "2"):
        res = CliRunner().invoke(main, [*args, str(tmp_path / jobs), "--jobs", jobs])
        assert res.exit_code == 0, res.output
    one, two = _rrd_contents(tmp_path / "1"), _rrd_contents(tmp_path / "2")
    assert len(one) == 4 and one == two


def _kill_for(trial_id, real):
    def write(src, *args):
        if src.trial_id == trial_id:
            os.kill(os.getpid(), signal.SIGKILL)
        return real(src, *args)

    return write


def test_an_rrd_whose_worker_or_recording_fails_is_listed_in_its_place(
    small_dataset, tmp_path, monkeypatch
):
    """On two processes: a recording that cannot be opened any more is listed, a worker
    killed while writing a trial's .rrd fails only that trial, and the others are written
    (the failures in input order), and that tasks were run again is said."""
    import shutil

    import mts_eval.report.rerun_view as rerun_view
    from mts_eval.replay import ReplayConfig, replay_batch

    inputs = expand_inputs([str(small_dataset)])
    config = ReplayConfig(segmenter="logged")
    run = replay_batch(inputs, None, config)
    steps, trials = pd.DataFrame(run.steps), pd.DataFrame(run.trials)
    broken = tmp_path / "broken.bag"
    shutil.copy(inputs[0].path, broken)
    inputs[0] = replace(inputs[0], path=broken)
    broken.write_bytes(broken.read_bytes()[:3000])
    killed = str(trials["trial"].iloc[2])
    monkeypatch.setattr(rerun_view, "_write_rrd", _kill_for(killed, rerun_view._write_rrd))
    notes = []
    written, failed = rerun_view.trial_rrds(
        inputs, None, steps, config, tmp_path / "rrd", trials=trials, jobs=2, said=notes.append
    )
    assert len(notes) == 1 and notes[0].startswith("a worker process died with")
    assert [f["recording"] for f in failed] == [str(broken), str(inputs[2].path)]
    assert failed[1]["stage"] == "rerun" and "SIGKILL" in failed[1]["error"]
    assert sorted(p.name for p in written) == sorted(
        f"{t}.rrd" for t in trials["trial"].iloc[[1, 3]]
    )
