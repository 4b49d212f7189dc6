"""Replay, report and sweep end to end through the CLI on simulated recordings."""

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from mts_eval.cli import main
from mts_eval.fileio import code_digest, digest
from mts_eval.importers import expand_inputs, get_rig, open_trial
from mts_eval.model import GroundTruth
from tests.test_importers import write
from tests.trials import make_trial

RIG = get_rig("harvey-2019")


def _inputs(data):
    return expand_inputs([str(data)])


@pytest.fixture
def dataset(sim_dataset):
    """Four 'real'-grid scenes, both methods, sigma = 0 (the suite's shared dataset)."""
    return sim_dataset


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_ground_truth_replay_reproduces_logged_values(dataset, tmp_path):
    res = run("replay", dataset, "--segmenter", "ground-truth", "--out", tmp_path / "r")
    assert res.exit_code == 0, res.output
    steps = pd.read_parquet(tmp_path / "r" / "steps.parquet")
    assert {
        "trial",
        "step",
        "t_ns",
        "p_ref",
        "f_ref",
        "grad_x",
        "grad_y",
        "grad_z",
        "grad_norm",
        "stop",
        *(f"p_{i}" for i in range(9)),
    } <= set(steps.columns)
    rig = get_rig("harvey-2019")
    for inp in expand_inputs([str(dataset)]):
        trial = open_trial(inp.path, rig, inp.overrides).load()
        rows = steps[steps["trial"] == trial.trial_id].sort_values("step")
        assert len(rows) == len(trial)
        for step, (_, row) in zip(trial.steps, rows.iterrows(), strict=True):
            lv = step.logged
            assert row["p_ref"] == lv.p_ref  # exactly
            assert [row[f"p_{i}"] for i in range(9)] == list(lv.pixel_sizes)
            if trial.method == "3dmts":
                grad = np.array([row["grad_x"], row["grad_y"], row["grad_z"]])
                assert np.abs(grad - lv.gradient).max() < 1e-9
    trials = pd.read_csv(tmp_path / "r" / "trials.csv")
    assert {
        "trial",
        "method",
        "steps",
        "p_0",
        "p_N",
        "delta_area_pct",
        "area_ratio",
        "f_N",
        "stop_reason",
        "censored",
    } <= set(trials.columns)
    t3 = trials[trials["method"] == "3dmts"]
    assert not t3["censored"].any()
    doc = json.loads((tmp_path / "r" / "run.json").read_text())
    assert doc["parameters"]["segmenter"] == "ground-truth"
    assert len(doc["inputs"]) == 8 and all(len(i["sha256"]) == 64 for i in doc["inputs"])
    assert doc["code"] == code_digest()  # which code made it: the version number cannot tell
    again = run("replay", dataset, "--segmenter", "ground-truth", "--out", tmp_path / "r")
    assert again.exit_code == 2 and "use --force" in again.output


def tables(out):
    """A report's table.md without its last line, the command that made it."""
    text = (out / "table.md").read_text()
    last = text.rstrip("\n").rsplit("\n", 1)[1]
    assert last.startswith("Made by `mts-eval") and code_digest() in last
    return text[: -len(last) - 1]


def _trial_rows(dataset, tmp_path, name, *extra):
    res = run("replay", dataset, "--segmenter", "ground-truth", "--out", tmp_path / name, *extra)
    assert res.exit_code == 0, res.output
    trials = pd.read_csv(tmp_path / name / "trials.csv").set_index("trial")
    steps = pd.read_parquet(tmp_path / name / "steps.parquet")
    return trials, steps


@pytest.mark.slow
def test_counterfactual_stopping(dataset, tmp_path):
    base, steps = _trial_rows(dataset, tmp_path, "base")
    tid = next(t for t in base.index if t.endswith("3dmts") and base.loc[t, "steps"] > 8)
    rows = steps[steps["trial"] == tid].sort_values("step")
    wm, p_ref = rows["window_mean"].to_numpy(), rows["p_ref"].to_numpy()
    # a stricter eps: stop at the first step whose window mean is a new minimum below all
    # earlier ones (from step 5 on, once the authors' queue holds only real norms)
    k = next(k for k in range(5, len(wm) - 1) if wm[k] < wm[:k].min())
    strict, _ = _trial_rows(dataset, tmp_path, "strict", "--eps", repr(float(wm[k])))
    row = strict.loc[tid]
    assert row["steps"] == k and row["stop_reason"] == "gradient" and not row["censored"]
    assert row["delta_area_pct"] == pytest.approx(100 * (p_ref[k] - p_ref[0]))
    # f_N and the path are those of the step it stops at, not of the recorded end
    assert row["f_N"] == pytest.approx(rows["f_ref"].to_numpy()[k])
    xyz = rows[["x", "y", "z"]].to_numpy()[: k + 1]
    assert row["path_length"] == pytest.approx(np.linalg.norm(np.diff(xyz, axis=0), axis=1).sum())
    loose, _ = _trial_rows(dataset, tmp_path, "loose", "--eps", "0", "--p-max", "0.99")
    assert loose.loc[tid, "censored"] and loose.loc[tid, "stop_reason"] == "censored"
    assert (
        "censored: eps 0, p_max 0.99, k_max 125 would not have stopped" in loose.loc[tid, "notes"]
    )
    res = run(
        "report",
        dataset,
        "--by",
        "theta",
        "--segmenter",
        "ground-truth",
        "--eps",
        "0",
        "--p-max",
        "0.99",
        "--max-trial-plots",
        "0",
        "--out",
        tmp_path / "rep-loose",
    )
    assert (
        "censored" in res.output and "censored" in (tmp_path / "rep-loose" / "table.md").read_text()
    )


@pytest.mark.slow
def test_report_tables(small_dataset, tmp_path):
    res = run(
        "report", small_dataset, "--by", "theta", "--segmenter", "ground-truth",
        "--max-trial-plots", "0", "--out", tmp_path / "rep",
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    for name in ("table.md", "table.csv", "table.tex", "table.html", "trials.csv", "run.json"):
        assert (tmp_path / "rep" / name).stat().st_size > 0
    assert code_digest() in (tmp_path / "rep" / "table.html").read_text()
    table = pd.read_csv(tmp_path / "rep" / "table.csv")
    trials = pd.read_csv(tmp_path / "rep" / "trials.csv")
    for _, row in table.iterrows():
        g = trials[(trials["theta"] == row["theta"]) & (trials["method"] == "3dmts")]
        assert row["3dmts_delta_area_pct"] == pytest.approx(g["delta_area_pct"].mean())
    md = (tmp_path / "rep" / "table.md").read_text()
    assert md.split("\n\n")[0] in res.output and "**" in md
    assert r"\textbf" in (tmp_path / "rep" / "table.tex").read_text()
    for line in res.output.splitlines():  # what the console warned of, the table says too
        if line.startswith("warning: "):
            assert f"- {line.removeprefix('warning: ')}" in md


def test_a_renamed_recording_keeps_its_thumbnails(small_dataset, tmp_path):
    """The thumbnails are found by the recording's own trial id, not its file name: two
    recordings copied under other names, with no manifest, each get both views."""
    import shutil

    bags = [tmp_path / f"renamed{k}.bag" for k in range(2)]
    for bag, inp in zip(bags, _inputs(small_dataset), strict=False):
        shutil.copy(inp.path, bag)
    res = run("report", *bags, "--by", "theta", "--segmenter", "logged",
              "--max-trial-plots", "0", "--out", tmp_path / "rep")  # fmt: skip
    assert res.exit_code == 0, res.output
    trials = pd.read_csv(tmp_path / "rep" / "trials.csv")["trial"]
    assert len(trials) == 2 and not any(t.startswith("renamed") for t in trials)
    thumbs = sorted(p.name for p in (tmp_path / "rep" / "thumbs").iterdir())
    assert len(thumbs) == 4 and all(any(p.startswith(t) for t in trials) for p in thumbs)


BATCH_COMMANDS = {
    "replay": [],
    "report": ["--by", "theta", "--max-trial-plots", "0", "--rerun"],
    "sweep": ["--grid", "w1=1,0.5"],
    "view": [],
}


def _batch(command, inputs, out):
    where = ["--save", out] if command == "view" else ["--out", out]
    return run(command, *inputs, *BATCH_COMMANDS[command], "--segmenter", "logged", *where)


@pytest.mark.parametrize("command", sorted(BATCH_COMMANDS))
def test_batch_with_a_corrupt_recording(dataset, tmp_path, command):
    """Good trials are written with failures.csv, the failure is printed once, exit 1;
    with every input failing nothing is written and the exit code is 2."""
    good = sorted((dataset / "recordings").glob("*.bag"))[0]
    bad = tmp_path / "broken.bag"
    bad.write_bytes(good.read_bytes()[:5000])
    res = _batch(command, [good, bad], tmp_path / "b")
    assert res.exit_code == 1, res.output
    failed_lines = [ln for ln in res.output.splitlines() if ln.startswith("failed:")]
    assert len(failed_lines) == 1 and "broken.bag" in failed_lines[0]
    assert "Traceback" not in res.output
    failures = pd.read_csv(tmp_path / "b" / "failures.csv")
    assert failures.to_dict("records") == [
        {
            "recording": str(bad),
            "stage": "sweep" if command == "sweep" else "read",
            "error": failures.loc[0, "error"],
        }
    ]
    if command != "view":
        doc = json.loads((tmp_path / "b" / "run.json").read_text())
        assert "broken.bag" in doc["failed"][0]["error"]
        written = pd.read_csv(
            tmp_path / "b" / ("sweep_trials.csv" if command == "sweep" else "trials.csv")
        )
        assert set(written["trial"]) == {good.stem}
        if command == "report":  # the per-trial table links the .rrd that was written
            page = (tmp_path / "b" / "table.html").read_text()
            assert f"<a href='rrd/{good.stem}.rrd'>" in page
            assert (tmp_path / "b" / "rrd" / f"{good.stem}.rrd").exists()
            # and the tables say which trial they leave out
            for name in ("table.md", "table.html", "table.tex"):
                text = (tmp_path / "b" / name).read_text()
                assert "Failed trials" in text and str(bad) in text, name
        if command == "sweep":
            text = (tmp_path / "b" / "sweep.html").read_text()
            assert "Failed trials" in text and str(bad) in text
    else:
        assert sorted(p.name for p in (tmp_path / "b").iterdir()) == [
            "failures.csv",
            f"{good.stem}.rrd",
        ]
    res = _batch(command, [bad], tmp_path / "none")
    assert res.exit_code == 2 and "nothing written" in res.output, res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b", "broken.bag"]


def test_sweep_recombines_and_names_the_best(dataset, tmp_path):
    res = run(
        "sweep",
        dataset,
        "--segmenter",
        "rotated-hsv-gaussian",
        "--grid",
        "log_tau=-24:-12:4",
        "--grid",
        "w1=1.0,0.8",
        "--out",
        tmp_path / "s",
    )
    assert res.exit_code == 0, res.output
    assert "segmenter model built-in" in res.output  # the swept tau is no default
    assert "segmenter log_tau" not in res.output
    summary = pd.read_csv(tmp_path / "s" / "sweep.csv")
    assert len(summary) == 8 and set(summary["w1"]) == {1.0, 0.8}
    assert "best by mean 3DMTS delta_area_pct" in res.output
    rows = pd.read_csv(tmp_path / "s" / "sweep_trials.csv")
    # one sweep setting equals a plain replay with the same parameters
    one = rows[(rows["log_tau"] == -16.0) & (rows["w1"] == 1.0)].set_index("trial")
    seg = "rotated-hsv-gaussian:log_tau=-16"
    replayed, _ = _trial_rows_seg(dataset, tmp_path, seg)
    for tid, row in replayed.iterrows():
        assert one.loc[tid, "delta_area_pct"] == pytest.approx(row["delta_area_pct"], abs=1e-12)
        assert one.loc[tid, "steps"] == row["steps"]
    assert "chosen and measured on the same trials, its figure is biased up" in res.output
    # held out: chosen on two scenes, measured on the other two
    res = run(
        "sweep", dataset, "--grid", "log_tau=-24:-12:4", "--holdout", "0.5", "--out", tmp_path / "h"
    )
    assert res.exit_code == 0, res.output
    assert "on the 2 held-out scene(s), not used to choose it: mean 3DMTS" in res.output
    doc = json.loads((tmp_path / "h" / "run.json").read_text())
    rows = pd.read_csv(tmp_path / "h" / "sweep_trials.csv")
    assert doc["parameters"]["holdout"] == 0.5 and rows["held_out"].sum() == len(rows) / 2
    best = pd.read_csv(tmp_path / "h" / "sweep.csv").iloc[0]
    mine = rows[
        rows["held_out"] & (rows["log_tau"] == best["log_tau"]) & (rows["method"] == "3dmts")
    ]
    assert doc["held_out"]["3dmts_delta_area_pct"] == pytest.approx(mine["delta_area_pct"].mean())
    assert best["3dmts_n"] == 2  # ranked on the two chosen scenes only


def test_sweep_ranks_flags_ties_and_names_what_changes_nothing(dataset, tmp_path):
    """Replayed from logged p, weights cannot move the recorded path: every w1 gives the
    same dA, so all settings tie, w1 is named as changing nothing, and the printed replay
    command reproduces the best setting's numbers."""
    args = ["sweep", dataset, "--segmenter", "logged", "--grid", "w1=1,0.9,0.8"]
    res = run(*args, "--grid", "p_max=0.2,0.4", "--out", tmp_path / "s")
    assert res.exit_code == 0, res.output
    summary = pd.read_csv(tmp_path / "s" / "sweep.csv")
    assert list(summary["rank"]) == [1, 2, 3, 4, 5, 6]
    scored = summary.dropna(subset=["3dmts_delta_area_pct"])
    col = scored["3dmts_delta_area_pct"]
    assert col.is_monotonic_decreasing and len(scored) == 3  # no trial scored: last
    assert (scored["3dmts_delta_area_pct_lo"] <= col).all() and (
        col <= scored["3dmts_delta_area_pct_hi"]
    ).all()
    for _, g in summary.groupby("p_max"):
        assert g["3dmts_delta_area_pct"].nunique(dropna=False) == 1  # w1 changes nothing
    top = summary[summary["p_max"] == summary.loc[0, "p_max"]]
    assert list(top["tie_with_best"]) == [False, True, True]
    assert "w1 changes nothing over this grid" in res.output
    # the logged p have no threshold: log_tau is no setting, not "log_tau=nan"
    assert "in every setting: segmenter=logged, geometry=recorded\n" in res.output
    doc = json.loads((tmp_path / "s" / "run.json").read_text())
    assert doc["inert"] == ["w1"] and doc["replay_command"] in res.output
    command = doc["replay_command"].split()[1:]  # mts-eval replay ...
    assert command[-1] == "REPLAY_DIR"
    res = run(*command[:-1], tmp_path / "best")
    assert res.exit_code == 0, res.output
    best = pd.read_csv(tmp_path / "best" / "trials.csv")
    used = best[(best["method"] == "3dmts") & ~best["censored"]]
    assert used["delta_area_pct"].mean() == pytest.approx(summary.loc[0, "3dmts_delta_area_pct"])


def test_report_by_any_condition_of_a_manifest(dataset, tmp_path):
    """--by takes any condition key the trials record, e.g. one a manifest adds."""
    from mts_eval.layout.manifest import read_manifest, write_manifest

    _, inputs = read_manifest(dataset / "manifest.toml")
    trials = [
        {
            "recording": str(i.path),
            "trial_id": i.overrides["trial_id"],
            "method": i.overrides["method"],
            "condition": {"leaf": "dense" if n % 4 < 2 else "sparse"},
        }
        for n, i in enumerate(inputs)
    ]
    (tmp_path / "m").mkdir()
    write_manifest(tmp_path / "m" / "manifest.toml", {"name": "leaves"}, trials)
    res = run(
        "report",
        tmp_path / "m",
        "--by",
        "leaf",
        "--segmenter",
        "logged",
        "--max-trial-plots",
        "0",
        "--out",
        tmp_path / "rep",
    )
    assert res.exit_code == 0, res.output
    table = pd.read_csv(tmp_path / "rep" / "table.csv")
    assert list(table["leaf"]) == ["dense", "sparse"]
    assert list(table["3dmts_n"] + table["3dmts_censored"]) == [2, 2]
    res = run(
        "report", tmp_path / "m", "--by", "leef", "--segmenter", "logged", "--out", tmp_path / "x"
    )
    assert res.exit_code == 2 and "no such condition" in res.output and "leaf" in res.output
    assert not (tmp_path / "x").exists()
    # a number given as text in one entry and as a number in another is one value: one
    # row, as a report read back from trials.csv has it (it showed two rows of "45")
    for n, t in enumerate(trials):
        t["condition"] = {"theta": "45" if n % 2 else 45}
    write_manifest(tmp_path / "m" / "manifest.toml", {"name": "typed"}, trials, force=True)
    args = ["--segmenter", "logged", "--max-trial-plots", "0"]
    res = run("report", tmp_path / "m", "--by", "theta", *args, "--out", tmp_path / "t")
    assert res.exit_code == 0, res.output
    table = pd.read_csv(tmp_path / "t" / "table.csv")
    assert list(table["theta"]) == [45] and int(table["pairs"].iloc[0]) == 4
    res = run("replay", tmp_path / "m", *args[:2], "--out", tmp_path / "rp")
    back = run("report", tmp_path / "rp", "--by", "theta", *args[2:], "--out", tmp_path / "t2")
    assert back.exit_code == 0, back.output
    assert tables(tmp_path / "t2") == tables(tmp_path / "t")


def _trial_rows_seg(dataset, tmp_path, seg):
    res = run(
        "replay", dataset, "--segmenter", seg, "--w1", "1", "--w2", "0", "--out", tmp_path / "seg"
    )
    assert res.exit_code == 0, res.output
    return pd.read_csv(tmp_path / "seg" / "trials.csv").set_index("trial"), None


def test_segment_eval_and_fit_on_a_dataset(small_dataset, tmp_path):
    res = run("segment", "eval", small_dataset, "--tau-grid=-30:-10:5", "--out", tmp_path / "ev")
    assert res.exit_code == 0, res.output
    table = pd.read_csv(tmp_path / "ev" / "segment_eval.csv")
    assert table["iou"].max() > 0.9  # the default model segments the simulated pepper
    images = sum(
        9 * len(open_trial(i.path, RIG, i.overrides).load()) for i in _inputs(small_dataset)
    )
    assert f"{images} labelled image(s) of 4 trial(s)" in res.output
    assert "warning" not in res.output  # the manifest names the rig
    res = run("segment", "fit", small_dataset, "--out", tmp_path / "m.toml")
    assert res.exit_code == 0 and "fitted on" in res.output


def test_segment_eval_and_fit_say_what_they_left_out(small_dataset, tmp_path):
    """A trial that cannot be read is listed and left out whole (exit 1, failures.csv),
    the others scored as alone; camera images without a label image are counted in a
    warning; with no labelled image at all, one error line and nothing written. (A
    corrupt trial failed the whole command; the images used were never counted.)"""
    good = [str(i.path) for i in _inputs(small_dataset)][:2]
    bad = tmp_path / "broken.bag"
    bad.write_bytes(Path(good[0]).read_bytes()[:5000])
    grid = "--tau-grid=-30:-10:5"
    alone = run("segment", "eval", *good, grid, "--out", tmp_path / "a")
    assert alone.exit_code == 0, alone.output
    res = run("segment", "eval", *good, bad, grid, "--out", tmp_path / "b")
    assert res.exit_code == 1 and "Traceback" not in res.output, res.output
    failed = [ln for ln in res.output.splitlines() if ln.startswith("failed:")]
    assert len(failed) == 1 and "broken.bag" in failed[0]
    assert pd.read_csv(tmp_path / "b" / "failures.csv")["recording"].tolist() == [str(bad)]
    pd.testing.assert_frame_equal(
        pd.read_csv(tmp_path / "a" / "segment_eval.csv"),
        pd.read_csv(tmp_path / "b" / "segment_eval.csv"),
    )
    fit = run("segment", "fit", *good, bad, "--out", tmp_path / "m.toml")
    assert fit.exit_code == 1 and "1 trial(s) failed (listed above)" in fit.output
    assert (tmp_path / "m.toml").exists()
    unlabelled = write(tmp_path, "ros1", make_trial(n_steps=2, labels=False), name="plain")
    res = run("segment", "eval", good[0], unlabelled, grid, "--out", tmp_path / "c")
    assert res.exit_code == 0, res.output
    assert "warning: 18 camera image(s) without a label image left out" in res.output
    assert "warning: 2 trial(s): assumed rig harvey-2019 (none chosen or named)" in res.output
    again = run("segment", "eval", good[0], grid, "--rig", "harvey-2019", "--out", tmp_path / "f")
    assert again.exit_code == 0 and "warning" not in again.output, again.output
    trial = make_trial(n_steps=2)
    small = {i: lab[:-2] for i, lab in trial.steps[1].ground_truth.labels.items()}
    steps = (trial.steps[0], replace(trial.steps[1], ground_truth=GroundTruth(small)))
    odd = write(tmp_path, "ros1", replace(trial, steps=steps), name="odd")
    res = run("segment", "eval", good[0], odd, grid, "--out", tmp_path / "e")
    assert res.exit_code == 1 and "Traceback" not in res.output, res.output
    assert "step 1 camera 0: label image 32x22 is not the size of its image 32x24" in res.output
    none = run("segment", "eval", unlabelled, bad, grid, "--out", tmp_path / "d")
    assert none.exit_code == 2 and "no ground-truth label images" in none.output
    assert f"1 could not be read; the first: {bad}" in none.output
    assert not (tmp_path / "d").exists()


def test_report_from_a_replay_folder(dataset, tmp_path):
    assert (
        run("replay", dataset, "--segmenter", "ground-truth", "--out", tmp_path / "r").exit_code
        == 0
    )
    direct = run(
        "report",
        dataset,
        "--by",
        "theta",
        "--segmenter",
        "ground-truth",
        "--max-trial-plots",
        "0",
        "--out",
        tmp_path / "a",
    )
    assert direct.exit_code == 0, direct.output
    via = run(
        "report", tmp_path / "r", "--by", "theta", "--max-trial-plots", "1", "--out", tmp_path / "b"
    )
    assert via.exit_code == 0, via.output
    assert tables(tmp_path / "a") == tables(tmp_path / "b")
    assert (tmp_path / "b" / "overlay_by_theta.png").exists()
    assert len(list((tmp_path / "b").glob("trial_*.png"))) == 1
    assert "warning" not in via.output
    # settings given with a replay folder change nothing: said, not silently ignored
    args = ["report", tmp_path / "r", "--by", "theta", "--eps", "9", "--segmenter", "logged"]
    again = run(*args, "--max-trial-plots", "0", "--out", tmp_path / "c")
    assert again.exit_code == 0, again.output
    ignored = f"- {tmp_path / 'r'} is a replay folder, reported as it was replayed: "
    ignored += "--segmenter, --eps ignored (replay the recordings to apply them)\n"
    assert ignored[2:-1] in again.output
    warned = json.loads((tmp_path / "c" / "run.json").read_text())["warnings"]
    assert warned[0] == ignored[2:-1]  # recorded, not only said, and on the page
    assert tables(tmp_path / "c").replace(ignored, "") == tables(tmp_path / "b")
    # a replay folder beside other inputs is refused in one line, naming it
    both = run("report", tmp_path / "r", dataset, "--by", "theta", "--out", tmp_path / "d")
    assert both.exit_code == 2 and not (tmp_path / "d").exists()
    assert f"{tmp_path / 'r'} is a replay folder, which is read alone" in both.output


def test_a_replay_folder_of_other_code_says_so(small_dataset, tmp_path):
    """A report of a replay folder takes its per-trial numbers as they were replayed; when
    other code replayed them (or its run.json names none, as before it recorded it), the
    report said nothing, and its run.json named only the code that made the tables."""
    res = run("replay", small_dataset, "--segmenter", "ground-truth", "--out", tmp_path / "r")
    assert res.exit_code == 0, res.output
    doc = json.loads((tmp_path / "r" / "run.json").read_text())
    cases = {"b" * 64: "replayed by other mts-eval code (files SHA-256 bbbbbbbbbbbb...)"}
    cases[None] = "replayed by mts-eval code its run.json does not name"
    for code, said in cases.items():
        old = {k: v for k, v in doc.items() if k != "code"} | ({"code": code} if code else {})
        (tmp_path / "r" / "run.json").write_text(json.dumps(old))
        out = tmp_path / f"rep-{code is None}"
        rep = run("report", tmp_path / "r", "--by", "theta", "--max-trial-plots", "0", "--out", out)
        assert rep.exit_code == 0, rep.output
        line = f"warning: {tmp_path / 'r'} was {said}"
        assert line in rep.output and f"this code's ({code_digest()[:12]}...)" in rep.output
        kept = json.loads((out / "run.json").read_text())
        assert any(w.startswith(line[len("warning: ") :]) for w in kept["warnings"])
        assert kept["code"] == code_digest() and said in (out / "table.md").read_text()


@pytest.mark.slow
def test_logged_replay_reproduces_noisy_simulated_runs(tmp_path):
    """Table I conditions add noise to p (sigma); replaying the logged p reproduces each
    run's stop step and metrics exactly, and names each failure's file."""
    out = tmp_path / "t2"
    res = run("simulate", out, "--grid", "table2", "--trials", "2", "--seed", "5")
    assert res.exit_code == 0, res.output
    res = run("replay", out, "--segmenter", "logged", "--out", tmp_path / "r")
    assert res.exit_code == 0, res.output
    sim = pd.read_csv(out / "summary.csv").set_index("trial")
    rep = pd.read_csv(tmp_path / "r" / "trials.csv").set_index("trial")
    assert (sim["sigma"] > 0).all()
    for tid, row in sim.iterrows():
        assert rep.loc[tid, "steps"] == row["steps"]
        for col in ("p_0", "p_N", "delta_area_pct", "f_N"):
            assert rep.loc[tid, col] == pytest.approx(row[col], abs=1e-12)
    for by in ("theta", "w", "r", "sigma"):  # plots and .rrd files once
        extra = ["--rerun"] if by == "theta" else ["--max-trial-plots", "0"]
        res = run("report", tmp_path / "r", "--by", by, *extra, "--out", tmp_path / f"rep-{by}")
        assert res.exit_code == 0, res.output
        table = pd.read_csv(tmp_path / f"rep-{by}" / "table.csv")
        assert set(table[by].astype(str)) == set(sim[by].astype(str))
    assert len(list((tmp_path / "rep-theta" / "rrd").glob("*.rrd"))) == len(sim)


@pytest.mark.slow
def test_sweep_on_a_local_dask_cluster_matches_processes(small_dataset, tmp_path):
    pytest.importorskip("distributed")
    args = [
        "sweep",
        small_dataset,
        "--segmenter",
        "rotated-hsv-gaussian",
        "--grid",
        "log_tau=-20:-14:2",
        "--grid",
        "eps=1.0,1.5",
    ]
    local = run(*args, "--jobs", "2", "--out", tmp_path / "p")
    assert local.exit_code == 0, local.output
    dask = run(*args, "--jobs", "2", "--dask", "local", "--out", tmp_path / "d")
    assert dask.exit_code == 0, dask.output
    a = pd.read_csv(tmp_path / "p" / "sweep_trials.csv")
    b = pd.read_csv(tmp_path / "d" / "sweep_trials.csv")
    pd.testing.assert_frame_equal(a, b)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--geometry", "bogus"], "unknown geometry 'bogus'"),
        (["--segmenter", "nope"], "unknown segmenter 'nope'"),
        (["--rig", "nope"], "unknown rig 'nope'"),
        (["--eps", "nan"], "eps must be a finite number >= 0"),
        (["--eps", "-1"], "eps must be a finite number >= 0"),
        (["--p-max", "2"], "p_max must be in (0, 1]"),
        (["--w1", "inf"], "w1 must be a finite number >= 0"),
        (["--w1", "0", "--w2", "0"], "w1 and w2 are both 0"),
        (["--k-max", "-5"], "k_max must be a whole number >= 0"),
        (["--queue-init", "nan"], "queue_init must be a finite number >= 0"),
        (["--jobs", "0"], "--jobs must be at least 1"),
    ],
)
def test_bad_settings_fail_once_before_reading(dataset, tmp_path, args, message):
    res = run("replay", dataset, *args, "--out", tmp_path / "x")
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {message}")
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize(
    "grid, message",
    [
        ("eps=-1", "eps must be a finite number >= 0"),
        ("k_max=1.5", "k_max: 1.5 is not a whole number"),
        ("p_max=0,0.5", "p_max must be in (0, 1]"),
    ],
)
def test_bad_sweep_grids_fail_before_reading(dataset, tmp_path, grid, message):
    res = run("sweep", dataset, "--grid", grid, "--out", tmp_path / "x")
    assert res.exit_code == 2 and message in res.output and not (tmp_path / "x").exists()


@pytest.mark.parametrize(
    "command, args, message",
    [
        ("sweep", ["--eps", "2", "--grid", "eps=1,1.5"], "eps is set by --eps and by --grid"),
        ("sweep", ["--segmenter", "logged", "--grid", "segmenter=logged;ground-truth"],
         "segmenter is set by --segmenter and by --grid"),
        ("tune", ["--w1", "0.8", "--space", "w1=0.5:1"], "w1 is set by --w1 and by --space"),
        ("sweep", ["--segmenter", "rotated-hsv-gaussian:log_tau=-25", "--grid", "log_tau=-20,-15"],
         "sets a threshold and the thresholds are swept too"),
        ("tune", ["--segmenter", "rotated-hsv-gaussian:tau=1e-9", "--space", "log_tau=-20:-15"],
         "sets a threshold and the thresholds are swept too"),
        ("segment eval", ["--segmenter", "rotated-hsv-gaussian:tau=1e-9", "--tau-grid=-30:-10:5"],
         "sets a threshold and the thresholds are swept too"),
        ("replay", ["--segmenter", "rotated-hsv-gaussian:log_tau=-25,log_tau=-15"],
         "parameter 'log_tau' is given twice"),
    ],
)  # fmt: skip
def test_a_setting_given_and_swept_is_refused(dataset, tmp_path, command, args, message):
    """``sweep --eps 2 --grid eps=1,1.5`` swept the grid's values and dropped the --eps
    given, unsaid; so did a tau grid beside a segmenter spec with its own threshold (and
    the reproduce command it printed named log_tau twice, the last one winning). Now each
    is refused before anything is read."""
    res = run(*command.split(), dataset, *args, "--out", tmp_path / "x")
    assert res.exit_code == 2 and message in res.output, res.output
    assert not (tmp_path / "x").exists()


def test_tiny_and_zero_inputs(tmp_path):
    tiny = tmp_path / "tiny.mcap"
    tiny.write_bytes(b"abc")
    res = run("info", tiny)
    assert res.exit_code == 2 and "not a readable MCAP file" in res.output
    res = run("simulate", tmp_path / "s", "--trials", "0")
    assert res.exit_code == 2 and "the number of trials must be at least 1" in res.output


def test_sweep_over_geometries_and_a_mismatched_one(dataset, tmp_path):
    res = run(
        "sweep",
        dataset,
        "--segmenter",
        "ground-truth",
        "--grid",
        "geometry=harvey-2019;sphere:r=0.06",
        "--out",
        tmp_path / "g",
    )
    assert res.exit_code == 0, res.output
    rows = pd.read_csv(tmp_path / "g" / "sweep_trials.csv")
    a = rows[rows["geometry"] == "harvey-2019"].set_index("trial")
    b = rows[rows["geometry"] == "sphere:r=0.06"].set_index("trial")
    assert len(a) == len(b) == 8 and (a["p_0"] == b["p_0"]).all()  # same images, same p
    grads = []
    for geom in ("harvey-2019", "sphere:r=0.06"):
        out = tmp_path / geom.replace(":", "_")
        assert (
            run(
                "replay", dataset, "--segmenter", "ground-truth", "--geometry", geom, "--out", out
            ).exit_code
            == 0
        )
        grads.append(pd.read_parquet(out / "steps.parquet")["grad_norm"].to_numpy())
    assert not np.allclose(grads[0], grads[1])  # same p, other offsets: other gradients
    four = tmp_path / "four.toml"
    four.write_text(
        "reference_index = 0\nimage_size = [224, 224]\nfov_deg = [60, 60]\n"
        "offsets = [[0,0,0],[0.02,0,0],[0,0.02,0],[0,0,0.02]]\n"
    )
    res = run(
        "replay",
        dataset,
        "--segmenter",
        "ground-truth",
        "--geometry",
        four,
        "--out",
        tmp_path / "m",
    )
    assert res.exit_code == 2 and "has 4 cameras with reference 0" in res.output
    assert "no trial could be replayed" in res.output and not (tmp_path / "m").exists()


def test_camera_subsets_closed_loop_replay_and_sweep(tmp_path):
    """simulate --geometry with a subset runs the controller on those cameras (every camera
    is still recorded); a logged replay reproduces its steps and dA exactly; replaying the
    full array's recording with the subset adds angle_to_full_deg; sweep takes cameras=."""
    out = tmp_path / "plus"
    args = ["simulate", out, "--grid", "real", "--trials", "2", "--seed", "4", "--method", "3dmts"]
    res = run(*args, "--geometry", "harvey-2019:cameras=plus")
    assert res.exit_code == 0, res.output
    res = run("replay", out, "--segmenter", "logged", "--out", tmp_path / "r")
    assert res.exit_code == 0, res.output
    sim = pd.read_csv(out / "summary.csv").set_index("trial")
    rep = pd.read_csv(tmp_path / "r" / "trials.csv").set_index("trial")
    assert set(rep["array"]) == {"harvey-2019:cameras=plus"}
    for tid, row in rep.iterrows():
        assert row["steps"] == sim.loc[tid, "steps"]
        assert row["delta_area_pct"] == pytest.approx(sim.loc[tid, "delta_area_pct"], abs=1e-12)
    steps = pd.read_parquet(tmp_path / "r" / "steps.parquet")
    assert steps["angle_to_full_deg"].notna().all() and steps["angle_to_true_deg"].notna().any()
    res = run(
        "replay",
        out,
        "--segmenter",
        "logged",
        "--geometry",
        "cameras=all",
        "--out",
        tmp_path / "all",
    )
    assert res.exit_code == 0
    assert "angle_to_full_deg" not in pd.read_parquet(tmp_path / "all" / "steps.parquet")
    res = run(
        "sweep",
        out,
        "--segmenter",
        "logged",
        "--grid",
        "cameras=all,plus,corners",
        "--metric",
        "angle_to_true_deg",
        "--out",
        tmp_path / "s",
    )
    assert res.exit_code == 0, res.output
    summary = pd.read_csv(tmp_path / "s" / "sweep.csv")
    assert set(summary["geometry"]) == {"cameras=all", "cameras=plus", "cameras=corners"}
    plus = summary.set_index("geometry").loc["cameras=plus", "3dmts_angle_to_true_deg"]
    assert plus == pytest.approx(rep["angle_to_true_deg"].median())


def test_two_datasets_with_the_same_trial_ids_stay_apart(dataset, tmp_path):
    """Every simulated dataset names its trials t0000-3dmts, ...: reported together, their
    trials were merged (steps of two runs under one id) and paired across datasets. Now
    each becomes <dataset>/<id>, pairs stay within a dataset, and two recordings given
    directly under one id are refused."""
    other = tmp_path / "other"  # a scene of another seed: ids t0000-* again
    res = run("simulate", other, "--grid", "real", "--trials", "1", "--seed", "4")
    assert res.exit_code == 0, res.output
    res = run("replay", dataset, other, "--segmenter", "logged", "--out", tmp_path / "r")
    assert res.exit_code == 0, res.output
    trials = pd.read_csv(tmp_path / "r" / "trials.csv")
    assert len(trials) == 10 and trials["trial"].is_unique
    assert set(trials["trial"].str.split("/").str[0]) == {dataset.name, "other"}
    steps = pd.read_parquet(tmp_path / "r" / "steps.parquet")
    assert (steps.groupby("trial")["step"].nunique() == steps.groupby("trial").size()).all()
    res = run(
        "report",
        tmp_path / "r",
        "--by",
        "theta",
        "--max-trial-plots",
        "0",
        "--out",
        tmp_path / "rep",
    )
    assert res.exit_code == 0, res.output
    table = pd.read_csv(tmp_path / "rep" / "table.csv")
    assert table["pairs"].sum() == 5  # 4 + 1 scenes, none paired across the datasets
    one = sorted((dataset / "recordings").glob("t0000-3dmts*"))[0]
    res = run(
        "replay",
        one,
        other / "recordings" / one.name,
        "--segmenter",
        "logged",
        "--out",
        tmp_path / "dup",
    )
    assert res.exit_code == 2 and "distinct trial_id" in res.output
    assert not (tmp_path / "dup").exists()
    # sweep and tune refuse them too: before, sweep paired the two as one trial
    two = [one, other / "recordings" / one.name, "--segmenter", "logged"]
    for command, *args in (("sweep", "--grid", "w1=1,0.8"), ("tune", "--space", "w1=0.5:1")):
        res = run(command, *two, *args, "--out", tmp_path / command)
        assert res.exit_code == 2 and "distinct trial_id" in res.output, res.output
        assert not (tmp_path / command).exists()


def test_a_recording_given_twice_is_refused(dataset, tmp_path):
    """A dataset named twice, a manifest listing a file twice, a recording given as a file
    and by its dataset, or with a copy of it: replayed twice, its trial counted twice in
    every mean (the summary's n and mean delta-A weighed it double), unsaid. Now one
    error line."""
    from mts_eval.layout.manifest import read_manifest, write_manifest

    one = sorted((dataset / "recordings").glob("t0000-3dmts*"))[0]
    _, inputs = read_manifest(dataset / "manifest.toml")
    first = {"recording": str(inputs[0].path.resolve()), **inputs[0].overrides}
    write_manifest(tmp_path / "m" / "manifest.toml", {"name": "twice"}, [first, first])
    cases = {
        "dataset twice": ([dataset, dataset], "both times"),
        "file twice": (
            [one, Path(str(one).replace("/recordings/", "/recordings/../recordings/"))],
            "both",
        ),
        "file and its dataset": ([one, dataset], "the command line and manifest"),
        "manifest listing it twice": ([tmp_path / "m"], "both times"),
        "a copy": ([one, tmp_path / "copy.bag"], "hold the same bytes"),
    }
    (tmp_path / "copy.bag").write_bytes(one.read_bytes())
    (tmp_path / "empty1.bag").write_bytes(b"")  # empty files fail one by one, as before
    (tmp_path / "empty2.bag").write_bytes(b"")
    res = run("replay", one, tmp_path / "empty1.bag", tmp_path / "empty2.bag", "--segmenter",
              "logged", "--out", tmp_path / "e")  # fmt: skip
    assert res.exit_code == 1 and res.output.count("failed:") == 2, res.output
    for name, (inputs_given, by) in cases.items():
        for command, *more in (("replay",), ("sweep", "--grid", "w1=1,0.8")):
            out = tmp_path / f"{command}-{len(inputs_given)}"
            res = run(command, *inputs_given, "--segmenter", "logged", *more, "--out", out)
            assert res.exit_code == 2, (name, res.output)
            assert by in res.output, (name, res.output)
            assert res.output.count("error:") == 1 and not out.exists(), name


def test_a_robot_that_does_not_move_as_the_recording_is_said(dataset, tmp_path):
    """m(q) is computed on the rig's robot at the recorded joints. Joint states in degrees
    (or another URDF, another robot_frame) moved that robot's camera elsewhere than the
    recorded pose, unsaid; now fk_error_mm (0 for the simulator's own recordings) and,
    where m weighs in f (w2 > 0), a warning."""
    import dataclasses

    from mts_eval.geometry import get_geometry
    from mts_eval.model import Trial
    from mts_eval.sim.recorder import write_trial

    one = sorted((dataset / "recordings").glob("t0000-3dmts*"))[0]
    src = open_trial(one, get_rig("harvey-2019"))
    steps = tuple(
        dataclasses.replace(s, joint_positions=np.degrees(s.joint_positions)) for s in src.steps()
    )
    meta = {**src.meta, "trial_id": "deg-3dmts"}
    src.close()
    trial = Trial("deg-3dmts", src.method, steps, src.condition)
    bag = write_trial(tmp_path / "deg.bag", "ros1", trial, get_rig("harvey-2019"),
                      get_geometry("harvey-2019"), meta)  # fmt: skip
    for w2, said in ((0.1, True), (0.0, False)):
        out = tmp_path / f"r{w2}"
        res = run("replay", one, bag, "--segmenter", "logged", "--w2", w2, "--out", out)
        assert res.exit_code == 0, res.output
        assert ("1 trial(s): the rig's robot" in res.output) == said, res.output
        errors = pd.read_csv(out / "trials.csv").set_index("trial")["fk_error_mm"]
        assert errors.min() < 1e-6 and errors.max() > 50, errors
    # a sweep says it where any of its settings weighs m (w1 = 0.8: w2 = 0.2), not only the first
    res = run("sweep", bag, "--segmenter", "logged", "--grid", "w1=1,0.8", "--out", tmp_path / "s")
    assert res.exit_code == 0 and "1 trial(s): the rig's robot" in res.output, res.output


def test_a_naive_trial_without_its_view_after_the_move_is_censored(dataset, tmp_path):
    """A naive recording that ends before the view after its move (one capture) was
    scored at its start view: delta-A 0, counted in every mean and pair, unsaid. Now it
    is censored, saying why; one whose recorded stop says it never moved (no target) is
    scored as it is."""
    from mts_eval.geometry import get_geometry
    from mts_eval.model import Trial
    from mts_eval.sim.recorder import write_trial

    one = sorted((dataset / "recordings").glob("t0000-naive*"))[0]
    src = open_trial(one, get_rig("harvey-2019"))
    first = tuple(src.steps())[:1]
    src.close()
    bags = []
    for stop in ("moved", "no_target"):
        meta = {**src.meta, "trial_id": f"{stop}-naive", "stop_reason": stop}
        trial = Trial(f"{stop}-naive", "naive", first, src.condition)
        bags.append(write_trial(tmp_path / f"{stop}.bag", "ros1", trial, get_rig("harvey-2019"),
                                get_geometry("harvey-2019"), meta))  # fmt: skip
    res = run("replay", *bags, "--segmenter", "logged", "--out", tmp_path / "r")
    assert res.exit_code == 0 and "1 censored" in res.output, res.output
    trials = pd.read_csv(tmp_path / "r" / "trials.csv").set_index("trial")
    moved = trials.loc["moved-naive"]
    assert moved["censored"] and "after its move is not recorded" in moved["notes"]
    assert not trials.loc["no_target-naive", "censored"]


def test_sweep_writes_its_page_and_plot(dataset, tmp_path):
    res = run(
        "sweep",
        dataset,
        "--segmenter",
        "logged",
        "--grid",
        "w1=1,0.8",
        "--grid",
        "p_max=0.2,0.3,0.4",
        "--out",
        tmp_path / "s",
    )
    assert res.exit_code == 0, res.output
    page = (tmp_path / "s" / "sweep.html").read_text()
    assert "<img src='sweep.png'" in page and "reproduce it: mts-eval replay" in page
    assert "w1 changes nothing" in page  # the warning, on the page too
    assert code_digest() in page and "<th>command</th>" in page  # how it was made
    png = (tmp_path / "s" / "sweep.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_export_with_a_corrupt_recording_exports_the_others(dataset, tmp_path):
    """A recording that fails to read is listed (console, failures.csv, the dataset card)
    and the other trials are exported; before, the export stopped at it."""
    good = sorted((dataset / "recordings").glob("*3dmts.bag"))[0]
    bad = tmp_path / "broken.bag"
    bad.write_bytes(good.read_bytes()[:5000])
    out = tmp_path / "ex"
    res = run("export", good, bad, "--segmenter", "logged", "--format", "parquet", "--out", out)
    assert res.exit_code == 1 and "broken.bag" in res.output, res.output
    card = (out / "README.md").read_text()
    assert "Failed trials" in card and str(bad) in card
    assert f"(mts-eval files SHA-256 `{code_digest()}`)" in card  # which code made it
    assert set(pd.read_csv(out / "failures.csv")["recording"]) == {str(bad)}
    assert pd.read_parquet(out / "data").shape[0] > 0


@pytest.mark.slow
def _exported(out):
    """Every split of an export's Parquet data, as one frame."""
    return pd.concat([pd.read_parquet(f) for f in (out / "data").glob("*.parquet")])


def test_export_training_data(dataset, tmp_path):
    """One example per step: the reference image as replayed, the replay's gradient
    direction and centring corrections; split by scene (none in two splits); the Parquet
    loads in Hugging Face datasets with its Image feature, the .mat in scipy in the
    authors' layout (BGR images H x W x 3 x N, targets N x 5)."""
    from scipy.io import loadmat

    import datasets

    out = tmp_path / "ex"
    res = run("export", dataset, "--segmenter", "logged", "--split", "0.5,0.25,0.25", "--out", out)
    assert res.exit_code == 0, res.output
    res = run("replay", dataset, "--segmenter", "logged", "--out", tmp_path / "r")
    steps = pd.read_parquet(tmp_path / "r" / "steps.parquet").set_index(["trial", "step"])
    loaded = datasets.load_dataset(
        "parquet",
        data_files={s: str(out / "data" / f"{s}.parquet") for s in ("train", "val", "test")},
        cache_dir=str(tmp_path / "hf"),  # not the user's ~/.cache, which each run would grow
    )
    assert isinstance(loaded["train"].features["image"], datasets.Image)
    scenes = {s: set(loaded[s]["scene"]) for s in loaded}
    assert [len(scenes[s]) for s in ("train", "val", "test")] == [2, 1, 1]
    assert not (scenes["train"] & scenes["val"]) and not (scenes["val"] & scenes["test"])
    assert sum(len(loaded[s]) for s in loaded) == len(steps)
    rig = get_rig("harvey-2019")
    inputs = {i.overrides["trial_id"]: i for i in expand_inputs([str(dataset)])}
    ex = loaded["train"][0]
    trial = open_trial(inputs[ex["trial"]].path, rig, inputs[ex["trial"]].overrides).load()
    ref = trial.steps[ex["step"]].image(4).rgb
    assert np.array_equal(np.asarray(ex["image"].convert("RGB")), ref)  # lossless
    row = steps.loc[(ex["trial"], ex["step"])]
    grad = row[["grad_x", "grad_y", "grad_z"]].to_numpy(float)
    got = [ex["grad_dir_x"], ex["grad_dir_y"], ex["grad_dir_z"]]
    assert np.allclose(got, grad / np.linalg.norm(grad), atol=1e-12)
    assert ex["d_pitch"] == pytest.approx(row["d_pitch"]) and ex["p_4"] == row["p_4"]
    mat = loadmat(out / "MTSdataset.mat")
    assert mat["Xtrain"].shape == (224, 224, 3, len(loaded["train"]))
    assert np.array_equal(mat["Xtrain"][..., 0], ref[..., ::-1])  # BGR, as the authors'
    assert np.allclose(mat["Ytrain"][0], [*got, ex["d_pitch"], ex["d_roll"]])
    card = (out / "README.md").read_text()
    assert all(f"`{c}`" in card for c in loaded["train"].column_names)
    frame = _exported(out)
    no_dir, no_turn = frame["grad_dir_x"].isna().sum(), frame["d_pitch"].isna().sum()
    said = f"direction in {no_dir} example(s) (a zero gradient), pitch and roll in {no_turn} ("
    assert said in card
    assert "mts-eval export" in card


def test_export_with_a_camera_subset_of_the_trials_own_array(small_dataset, tmp_path):
    """``--geometry cameras=plus`` names a subset of each trial's own array: the export
    takes the same reference images, with the subset's gradient targets."""
    frames = []
    for name, extra in (("all", []), ("plus", ["--geometry", "cameras=plus"])):
        out = tmp_path / name
        args = ["export", small_dataset, "--segmenter", "logged", "--format", "parquet"]
        res = run(*args, *extra, "--out", out)
        assert res.exit_code == 0, res.output
        frame = _exported(out)
        frames.append(frame.sort_values(["trial", "step"]).reset_index(drop=True))
    whole, plus = frames
    assert len(whole) == len(plus) and (whole["image"] == plus["image"]).all()
    assert not np.allclose(whole["grad_dir_x"], plus["grad_dir_x"], equal_nan=True)


def test_export_takes_the_image_of_the_geometrys_reference_camera(tmp_path):
    """An array whose reference is camera 0 exports camera 0's images (camera 4 was the
    harvey-2019 rig's reference, and the only one the tests' arrays had)."""
    import cv2

    from mts_eval.geometry import definition, get_geometry

    doc = definition(get_geometry("harvey-2019"))
    offsets = doc["offsets"]
    offsets[0], offsets[4] = offsets[4], offsets[0]
    text = f"offsets = {offsets}\nreference_index = 0\n"
    text += f"image_size = {list(doc['image_size'])}\nfov_deg = {list(doc['fov_deg'])}\n"
    (tmp_path / "ref0.toml").write_text(text)
    sim = tmp_path / "s"
    args = ["--grid", "real", "--trials", "1", "--method", "3dmts", "--seed", "2"]
    res = run("simulate", sim, *args, "--geometry", tmp_path / "ref0.toml")
    assert res.exit_code == 0, res.output
    out = tmp_path / "x"
    res = run("export", sim, "--segmenter", "logged", "--format", "parquet", "--out", out)
    assert res.exit_code == 0, res.output
    frame = _exported(out)
    (inp,) = expand_inputs([str(sim)])
    trial = open_trial(inp.path, get_rig("harvey-2019"), inp.overrides).load()
    for ex in frame.itertuples():
        png = np.frombuffer(ex.image["bytes"], np.uint8)
        rgb = cv2.imdecode(png, cv2.IMREAD_COLOR)[..., ::-1]
        assert np.array_equal(rgb, trial.steps[ex.step].image(0).rgb)


@pytest.mark.parametrize(
    ("n", "fractions", "sizes"),
    [
        (10, (0.75, 0.15, 0.1), [8, 1, 1]),
        (4, (0.5, 0.25, 0.25), [2, 1, 1]),
        (3, (1, 0, 0), [3, 0, 0]),
    ],
)
def test_scenes_split_by_the_nearest_counts_and_the_seed(n, fractions, sizes):
    """Each split takes the scenes its cumulative fraction rounds to (7.5 of 10 is 8), no
    scene in two; the seed alone decides which."""
    from mts_eval.report.export import SPLITS, split_scenes

    scenes = [f"s{i}" for i in range(n)]
    split = split_scenes(scenes * 2, fractions, seed=3)  # a scene of two trials is one scene
    assert sorted(split) == sorted(scenes)
    assert [sum(v == s for v in split.values()) for s in SPLITS] == sizes
    assert split_scenes(scenes[::-1], fractions, seed=3) == split


def test_an_example_of_a_zero_gradient_has_no_direction():
    """A zero gradient points nowhere: its direction is NaN (the card counts it and a fit
    leaves it out), not (0, 0, 0), which a loss would learn as a direction."""
    from mts_eval.report.export import _example

    row = {"grad_x": 0.0, "grad_y": 0.0, "grad_z": 0.0, "d_pitch": 0.1, "d_roll": -0.2}
    row |= {"p_ref": 0.1, "x": 0, "y": 0, "z": 0, "trial": "t", "method": "3dmts", "step": 0}
    row |= {"scene": "s", "p_4": 0.1}
    ex = _example(row, b"", "train")
    assert all(math.isnan(ex[f"grad_dir_{a}"]) for a in "xyz") and ex["grad_norm"] == 0
    ex = _example({**row, "grad_x": -3.0, "grad_z": 4.0}, b"", "train")
    assert [ex[f"grad_dir_{a}"] for a in "xyz"] == [-0.6, 0.0, 0.8] and ex["grad_norm"] == 5


def test_a_geometry_override_is_the_condition_r(tmp_path):
    """simulate --geometry sphere:r=0.03 on a grid of other radii records r = 0.03: the
    condition names the array the controllers used."""
    out = tmp_path / "s"
    res = run(
        "simulate",
        out,
        "--grid",
        "table2",
        "--trials",
        "2",
        "--method",
        "naive",
        "--geometry",
        "sphere:r=0.03,polar=30",
    )
    assert res.exit_code == 0, res.output
    assert set(pd.read_csv(out / "summary.csv")["r"]) == {0.03}


def test_a_replay_folder_keeps_its_inputs_as_replayed(dataset, tmp_path, monkeypatch):
    """report and view of a replay folder read the trials with the manifest's ids and
    conditions (they re-read the bare recordings, so <dataset>/<id> trials lost their plots
    and .rrd scalars), from any working directory (paths were relative)."""
    res = run("simulate", tmp_path / "copy", "--grid", "real", "--trials", "1", "--seed", "5")
    assert res.exit_code == 0, res.output  # another dataset whose ids are t0000-*
    monkeypatch.chdir(tmp_path)
    res = run("replay", "copy", dataset, "--segmenter", "logged", "--out", "r")
    assert res.exit_code == 0, res.output
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    res = run("view", tmp_path / "r", "--trial", "copy/t0000-3dmts", "--save", "t.rrd")
    assert res.exit_code == 0, res.output
    from tests.test_view import read_rrd

    rows = read_rrd(elsewhere / "t.rrd")[1]
    assert rows["/plots/p_ref"] and rows["/world/gradient"]  # the replay's values, matched


def test_a_recording_changed_since_its_replay_is_not_re_read(small_dataset, tmp_path):
    """report, view and export of a replay folder re-read its recordings for plots, .rrd
    files and training data. One changed in place since (re-simulated, re-exported) gave
    its new images beside the replay's numbers, unsaid; now run.json keeps each
    recording's SHA-256 and a changed one fails in one line while the others go on."""
    import shutil

    bags = sorted(i.path for i in expand_inputs([str(small_dataset)]))[:2]
    copies = [shutil.copy(b, tmp_path / b.name) for b in bags]
    res = run("replay", *copies, "--segmenter", "logged", "--out", tmp_path / "r")
    assert res.exit_code == 0, res.output
    data = bytearray(Path(copies[0]).read_bytes())
    data[len(data) // 2] ^= 0xFF
    Path(copies[0]).write_bytes(bytes(data))
    res = run("report", tmp_path / "r", "--by", "theta", "--rerun", "--out", tmp_path / "rep")
    assert res.exit_code == 1, res.output  # some trials failed: listed, the rest written
    assert f"{copies[0]}: changed since it was replayed" in res.output
    assert len(list((tmp_path / "rep" / "rrd").glob("*.rrd"))) == 1  # the other one
    assert len(pd.read_csv(tmp_path / "rep" / "failures.csv")) == 1
    # view of the other trial neither hashes nor lists the changed recording
    other = Path(copies[1]).stem
    res = run("view", tmp_path / "r", "--trial", other, "--save", tmp_path / "o.rrd")
    assert res.exit_code == 0 and "changed since" not in res.output, res.output
    res = run("export", tmp_path / "r", "--out", tmp_path / "x")
    assert res.exit_code == 1, res.output
    listed = pd.read_csv(tmp_path / "x" / "failures.csv")
    assert list(listed["recording"]) == [str(copies[0])]
    assert "changed since it was replayed" in listed["error"].iloc[0]


@pytest.mark.slow
@pytest.mark.parametrize("command", ["replay", "report", "sweep", "tune"])
def test_the_help_examples_run(small_dataset, tmp_path, monkeypatch, command):
    """Every example in the help of replay, report, sweep and tune runs as written (on the
    small test dataset in place of datasets/demo and of trial.bag, and a tenth of the
    trials of a tune)."""
    import shlex

    text = run(command, "--help").output
    block = text.split("Examples:")[1].split("Options:")[0].replace("\\\n", " ")
    examples = [ln.strip() for ln in block.splitlines() if ln.strip().startswith("mts-eval")]
    assert examples
    monkeypatch.chdir(tmp_path)
    bag = next(i.path for i in expand_inputs([str(small_dataset)]) if "3dmts" in i.path.name)
    for line in examples:
        args = shlex.split(
            line.replace("datasets/demo", str(small_dataset)).replace("trial.bag", str(bag))
        )
        if "--n-trials" in args:  # as written but shorter: 4 and 6 trials for 40 and 60
            at = args.index("--n-trials") + 1
            args[at] = str(int(args[at]) // 10)
        if command == "report" and "replays/demo" in line:  # the folder replay's example makes
            demo = ["--segmenter", "logged", "--out", "replays/demo"]
            replayed = run("replay", small_dataset, *demo)
            assert replayed.exit_code == 0, replayed.output
        res = run(*args[1:])
        assert res.exit_code == 0, (line, res.output)


@pytest.mark.slow
def test_tune_finds_a_setting_within_the_grid_best_interval(dataset, tmp_path):
    """TPE over log tau (the grid's ladder of thresholds) and w1 (the grid's choices) on
    the demo data: the best setting it finds lies within the full grid's best interval,
    and its numbers are the grid's for the same setting, to the last digit."""
    grid = run(
        "sweep", dataset, "--grid", "log_tau=-24:-12:13", "--grid", "w1=1,0.75,0.5",
        "--out", tmp_path / "grid",
    )  # fmt: skip
    assert grid.exit_code == 0, grid.output
    args = ["tune", dataset, "--space", "log_tau=-24:-12", "--tau-levels", "13"]
    res = run(*args, "--space", "w1=1,0.75,0.5", "--n-trials", "20", "--out", tmp_path / "t")
    assert res.exit_code == 0, res.output
    swept = pd.read_csv(tmp_path / "grid" / "sweep.csv")
    tuned = pd.read_csv(tmp_path / "t" / "tune.csv")
    col = "3dmts_delta_area_pct"
    assert swept.loc[0, f"{col}_lo"] <= tuned.loc[0, col] <= swept.loc[0, col]
    same = swept.set_index(["log_tau", "w1"]).loc[(tuned.loc[0, "log_tau"], tuned.loc[0, "w1"])]
    assert same[col] == tuned.loc[0, col] and same["3dmts_n"] == tuned.loc[0, "3dmts_n"]
    study = pd.read_csv(tmp_path / "t" / "study.csv")
    assert len(study) == 20 and set(study["state"]) <= {"COMPLETE", "PRUNED"}
    doc = json.loads((tmp_path / "t" / "run.json").read_text())
    assert doc["replay_command"] in res.output and doc["optuna_trials"] == 20
    assert (tmp_path / "t.study.db").is_file()  # beside --out, kept for a continuation
    command = doc["replay_command"].split()[1:-1]
    best = run(*command, tmp_path / "best")
    assert best.exit_code == 0, best.output
    replayed = pd.read_csv(tmp_path / "best" / "trials.csv")
    used = replayed[(replayed["method"] == "3dmts") & ~replayed["censored"]]
    assert used["delta_area_pct"].mean() == pytest.approx(tuned.loc[0, col], abs=1e-9)


def test_tune_continues_its_study_and_refuses_another(dataset, tmp_path):
    """The same command with more --n-trials continues the study in the SQLite file (the
    earlier trials unchanged); another space on that file is refused with one line and
    writes nothing."""
    args = ["tune", dataset, "--segmenter", "logged", "--space", "eps=0.5:3"]
    out = tmp_path / "t"
    assert run(*args, "--n-trials", "5", "--out", out).exit_code == 0
    first = pd.read_csv(out / "study.csv")
    res = run(*args, "--n-trials", "8", "--out", out, "--force")
    assert res.exit_code == 0, res.output
    study = pd.read_csv(out / "study.csv")
    assert len(study) == 8
    pd.testing.assert_frame_equal(study.iloc[:5], first)
    other = ["tune", dataset, "--segmenter", "logged", "--space", "p_max=0.2:0.6"]
    res = run(
        *other, "--n-trials", "3", "--study", tmp_path / "t.study.db", "--out", tmp_path / "o"
    )
    assert res.exit_code != 0 and "holds a study of other inputs or settings" in res.output
    assert not (tmp_path / "o").exists()


def test_a_study_is_not_continued_with_a_rig_profile_changed_in_place(small_dataset, tmp_path):
    """The study's setup named the inputs and settings but not the rig profile they were
    read with: a profile file edited between two tune runs continued one study over two
    readings of the recordings."""
    from mts_eval.importers import get_rig
    from mts_eval.layout.rig import rig_toml

    rig = tmp_path / "rig.toml"
    rig.write_text(rig_toml(get_rig("harvey-2019")))
    args = ["tune", small_dataset, "--segmenter", "logged", "--space", "eps=0.5:3", "--rig", rig]
    out = tmp_path / "t"
    assert run(*args, "--n-trials", "2", "--out", out).exit_code == 0
    assert run(*args, "--n-trials", "3", "--out", out, "--force").exit_code == 0  # continued
    rig.write_text(rig.read_text().replace("sync_tolerance = 0.025", "sync_tolerance = 0.03"))
    res = run(*args, "--n-trials", "4", "--out", out, "--force")
    assert res.exit_code != 0 and "holds a study of other inputs or settings" in res.output


def test_a_study_is_not_continued_with_other_code(small_dataset, tmp_path, monkeypatch):
    """A study continued after mts-eval's code changed mixed the objective values of two
    codes in one ranking (the version number does not change with the code); now the
    study's setup holds the code's digest, and other code is refused, saying why."""
    args = ["tune", small_dataset, "--segmenter", "logged", "--space", "eps=0.5:3"]
    out = tmp_path / "t"
    assert run(*args, "--n-trials", "2", "--out", out).exit_code == 0
    monkeypatch.setattr("mts_eval.tune.code_digest", lambda: "d" * 64)  # the code changed
    res = run(*args, "--n-trials", "3", "--out", out, "--force")
    assert res.exit_code == 2 and "Traceback" not in res.output
    said = f"{tmp_path / 't.study.db'}: its trials were scored by other mts-eval code ("
    assert said in res.output and "continuing would mix the two codes' values" in res.output
    assert len(pd.read_csv(out / "study.csv")) == 2  # the first run's, untouched


def test_tune_holds_out_scenes_the_study_never_sees(dataset, tmp_path):
    """--holdout 0.5: the study scores its settings on two of the four scenes only, and
    the best is measured on the other two; another split is another study."""
    args = ["tune", dataset, "--segmenter", "logged", "--space", "eps=0.5:3", "--n-trials", "4"]
    res = run(*args, "--holdout", "0.5", "--out", tmp_path / "h")
    assert res.exit_code == 0, res.output
    assert "on the 2 held-out scene(s), not used to choose it: mean 3DMTS" in res.output
    rows = pd.read_csv(tmp_path / "h" / "tune_trials.csv")
    held = rows[rows["held_out"]]
    assert held["trial"].str[:5].nunique() == 2 and (~rows["held_out"]).any()
    assert set(held["trial"]).isdisjoint(rows.loc[~rows["held_out"], "trial"])
    assert pd.read_csv(tmp_path / "h" / "tune.csv")["3dmts_n"].max() == 2
    doc = json.loads((tmp_path / "h" / "run.json").read_text())
    assert doc["held_out"]["3dmts_n"] == 2 and doc["parameters"]["holdout_seed"] == 0
    res = run(*args, "--holdout", "0.5", "--holdout-seed", "1", "--out", tmp_path / "h", "--force")
    assert res.exit_code != 0 and "holds a study of other inputs or settings" in res.output


def test_a_study_is_not_continued_over_a_recording_changed_in_place(dataset, tmp_path):
    """A tune study is continued only on the same inputs: the same paths whose bytes
    changed (a recording simulated again, say) are other inputs, and refused; before,
    only the paths were compared and the study went on, mixing objective values of two
    datasets."""
    good = sorted((dataset / "recordings").glob("*.bag"))[:3]
    copies = []
    for src in good[:2]:
        copies.append(tmp_path / src.name)
        copies[-1].write_bytes(src.read_bytes())
    args = ["tune", *copies, "--segmenter", "logged", "--space", "eps=0.5:3", "--n-trials", "2"]
    assert run(*args, "--out", tmp_path / "t").exit_code == 0
    copies[0].write_bytes(good[2].read_bytes())  # the same path, another recording
    res = run(*args[:-1], "3", "--out", tmp_path / "t", "--force")
    assert res.exit_code != 0 and "holds a study of other inputs or settings" in res.output


def test_tune_without_optuna_says_how_to_install_it(dataset, tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "optuna", None)  # import optuna raises ImportError
    res = run("tune", dataset, "--space", "w1=0.5:1", "--out", tmp_path / "t")
    assert res.exit_code != 0 and "pip install 'mts-eval[tune]'" in res.output
    assert not (tmp_path / "t").exists()


@pytest.mark.parametrize("p", [15.7, float("nan"), -0.1])
def test_a_segmenter_s_p_that_is_no_share_is_one_error_line(
    small_dataset, tmp_path, monkeypatch, p
):
    """A plugin's p as a percentage, a NaN or below 0 was scored as a share (every 3DMTS
    trial stopped at p_max at once with a percentage); now replay, sweep and simulate
    name the segmenter, the step, the camera and the value."""
    from mts_eval import segment
    from mts_eval.segment.base import Segmentation

    class Percent:
        name = "percent"

        def __init__(self, spec="percent"):
            self.spec = spec

        def segment(self, rgb, labels=None):
            return Segmentation(np.zeros(rgb.shape[:2], np.uint8), p, None)

        def sweep(self, rgb, log_taus):
            return np.full(len(log_taus), p)

    monkeypatch.setitem(segment.SEGMENTERS, "percent", Percent)
    said = f"step 0, camera 0: segmenter percent gave p = {p!r}: not a share of the image in [0, 1]"
    for args in (
        ["replay", small_dataset, "--segmenter", "percent"],
        ["sweep", small_dataset, "--segmenter", "percent", "--grid", "log_tau=-3,-2"],
        ["simulate", tmp_path / "sim", "--grid", "real", "--trials", "1", "--segmenter", "percent"],
    ):
        res = run(*args, "--out", tmp_path / "o") if args[0] != "simulate" else run(*args)
        assert res.exit_code == 2 and said in res.output, res.output
        assert not (tmp_path / "o").exists()


def test_a_plugin_segmenter_with_a_sweep_takes_a_tau_grid(dataset, tmp_path, monkeypatch):
    """Tau grids go to any segmenter with ``sweep`` (the SupportsSweep protocol), not only
    to rotated-hsv-gaussian: a toy one whose p is 0.01 k at the k-th threshold gives
    exactly those p at every step of every setting; one without a sweep is refused."""
    from mts_eval import segment
    from mts_eval.segment.base import Segmentation

    class Toy:
        name = "toy"

        def __init__(self, spec="toy"):
            self.spec = spec

        def segment(self, rgb, labels=None):
            return Segmentation(np.zeros(rgb.shape[:2], np.uint8), 0.0, None)

        def sweep(self, rgb, log_taus):
            return 0.01 * np.arange(1, len(log_taus) + 1)

    class Plain(Toy):
        sweep = None

    monkeypatch.setitem(segment.SEGMENTERS, "toy", Toy)
    monkeypatch.setitem(segment.SEGMENTERS, "plain", Plain)
    res = run("sweep", dataset, "--segmenter", "toy", "--grid", "log_tau=-3,-2,-1",
              "--out", tmp_path / "s")  # fmt: skip
    assert res.exit_code == 0, res.output
    rows = pd.read_csv(tmp_path / "s" / "sweep_trials.csv")
    for k, (_, g) in enumerate(rows.groupby("log_tau", sort=True)):
        assert (g["p_0"] == 0.01 * (k + 1)).all() and (g["p_N"] == 0.01 * (k + 1)).all()
    res = run("sweep", dataset, "--segmenter", "plain", "--grid", "log_tau=-3,-2",
              "--out", tmp_path / "p")  # fmt: skip
    assert res.exit_code == 2 and "needs a segmenter with a sweep" in res.output
    assert "failed:" not in res.output  # refused once, before any trial is read (was: each)


def test_a_segmenter_left_to_its_defaults_is_said(small_dataset, tmp_path):
    """``rotated-hsv-gaussian`` without a model segments with the built-in one, fitted to
    nothing the user recorded, at a threshold nobody chose: both are a warning line, in
    run.json and in the trials' ``assumed`` column, until the spec names them."""
    from mts_eval.segment import GaussianModel

    res = run("replay", small_dataset, "--out", tmp_path / "a")
    assert res.exit_code == 0, res.output
    said = [w for w in json.loads((tmp_path / "a" / "run.json").read_text())["warnings"]]
    assert any("segmenter model built-in (mu 64, 190, 150; var 64, 1600, 3600" in w for w in said)
    assert any("segmenter log_tau -17.12 (Mahalanobis distance 3)" in w for w in said)
    assert pd.read_csv(tmp_path / "a" / "trials.csv")["assumed"].str.contains("segmenter").all()
    GaussianModel().save(tmp_path / "m.toml")
    spec = f"rotated-hsv-gaussian:model={tmp_path / 'm.toml'},log_tau=-17.12"
    res = run("replay", small_dataset, "--segmenter", spec, "--out", tmp_path / "b")
    assert res.exit_code == 0, res.output
    assert "assumed segmenter" not in "".join(w for w in res.output.splitlines() if "warning" in w)


def test_p_from_another_segmenter_than_the_run_s_is_said(small_dataset, tmp_path):
    """The simulator's controllers measured p with the ground-truth labels (recorded in
    each trial); a replay that segments the images otherwise scores other p along the
    recorded path, and says so, per trial and as one warning line."""
    res = run("replay", small_dataset, "--out", tmp_path / "a")
    assert res.exit_code == 0, res.output
    said = "4 trial(s) scored on p from the images, segmented by rotated-hsv-gaussian, not by "
    assert (
        said + "ground-truth as in the run (segmenter 'logged' gives the p it used)" in res.output
    )
    sources = pd.read_csv(tmp_path / "a" / "trials.csv")["p_source"]
    assert sources.str.startswith("images, segmented by rotated-hsv-gaussian").all()
    res = run("replay", small_dataset, "--segmenter", "ground-truth", "--out", tmp_path / "b")
    assert res.exit_code == 0, res.output
    assert "scored on p" not in res.output
    assert (pd.read_csv(tmp_path / "b" / "trials.csv")["p_source"] == "images").all()


def test_an_eps_above_the_gradient_scale_is_said(small_dataset, tmp_path):
    """eps 1.5 is in the relative form's units. With the paper form (|grad f| about 0.6
    here) every 3DMTS trial stopped at step 5, when the authors' queue of 50s had emptied,
    and showed a dA a tenth of the recorded one with nothing said. Now each such trial is
    flagged and the replay says that the stop counts the window, not a falling gradient."""
    res = run("replay", small_dataset, "--gradient", "paper", "--out", tmp_path / "a")
    assert res.exit_code == 0, res.output
    assert "the eps rule stopped 2 of 2 3DMTS trial(s) whose |grad f| never exceeded" in res.output
    mts = pd.read_csv(tmp_path / "a" / "trials.csv").query("method == '3dmts'")
    assert mts["eps_above_gradient"].all() and (mts["steps"] == 5).all()
    res = run(
        "replay", small_dataset, "--gradient", "paper", "--eps", "0.3", "--out", tmp_path / "b"
    )
    assert res.exit_code == 0, res.output
    assert "never exceeded" not in res.output
    assert not pd.read_csv(tmp_path / "b" / "trials.csv")["eps_above_gradient"].any()


def test_jobs_default_to_the_usable_cores_and_change_no_result(
    small_dataset, tmp_path, monkeypatch
):
    import mts_eval.parallel as parallel
    import mts_eval.replay.batch as batch

    seen, real = [], batch.parallel_map

    def spy(fn, tasks, jobs, *args, **kwargs):
        seen.append((jobs, tasks[0][-1]))  # processes, and each one's threads
        return real(fn, tasks, jobs, *args, **kwargs)

    monkeypatch.setattr(batch, "parallel_map", spy)
    monkeypatch.setattr(parallel, "usable_cores", lambda: 2)
    monkeypatch.delenv("MTS_EVAL_JOBS")
    monkeypatch.delenv("MTS_EVAL_THREADS")
    args = ["replay", small_dataset, "--segmenter", "ground-truth", "--out"]
    assert run(*args, tmp_path / "a").exit_code == 0
    monkeypatch.setenv("MTS_EVAL_JOBS", "1")
    assert run(*args, tmp_path / "b").exit_code == 0
    assert seen == [(2, 1), (1, 2)]  # the two cores: in processes, or threads of one
    for name in ("trials.csv", "steps.parquet"):
        read = pd.read_csv if name.endswith("csv") else pd.read_parquet
        pd.testing.assert_frame_equal(read(tmp_path / "a" / name), read(tmp_path / "b" / name))


def test_threads_change_no_result_and_are_checked(small_dataset, tmp_path, monkeypatch):
    """A replay whose captures are segmented on two threads at once writes what one
    thread writes (and really ran the threaded kernel), also in worker processes and in
    a threshold sweep; --threads out of range is one error line, and a segmenter that
    segments one image at a time says so."""
    import mts_eval.segment.colour_table as colour_table

    calls, real = [], colour_table._mask_many

    def spy(*args):
        calls.append(len(args[0]))
        return real(*args)

    monkeypatch.setattr(colour_table, "_mask_many", spy)
    args = ["replay", small_dataset, "--out"]
    assert run(*args, tmp_path / "one", "--threads", "1").exit_code == 0
    assert not calls
    res = run(*args, tmp_path / "two", "--threads", "2")
    assert res.exit_code == 0, res.output
    assert calls and "--threads" not in res.output
    for name in ("trials.csv", "steps.parquet"):
        read = pd.read_csv if name.endswith("csv") else pd.read_parquet
        pd.testing.assert_frame_equal(read(tmp_path / "one" / name), read(tmp_path / "two" / name))
    for bad in ("0", "100000"):
        res = run(*args, tmp_path / "bad", "--threads", bad)
        assert res.exit_code != 0 and "--threads must be from 1 to" in res.output
        assert "Traceback" not in res.output and not (tmp_path / "bad").exists()
    res = run(*args, tmp_path / "gt", "--threads", "2", "--segmenter", "ground-truth")
    assert res.exit_code == 0
    assert "--threads 2: each capture on one thread: segmenter ground-truth" in res.output
    # worker processes forked after this one ran TBB's threads, on two threads each
    assert run(*args, tmp_path / "forked", "--jobs", "2", "--threads", "2").exit_code == 0
    pd.testing.assert_frame_equal(
        pd.read_parquet(tmp_path / "one" / "steps.parquet"),
        pd.read_parquet(tmp_path / "forked" / "steps.parquet"),
    )
    sweep = ["sweep", small_dataset, "--grid", "log_tau=-20:-14:4", "--out"]
    for n in ("1", "2"):
        assert run(*sweep, tmp_path / f"s{n}", "--threads", n).exit_code == 0
    pd.testing.assert_frame_equal(
        pd.read_csv(tmp_path / "s1" / "sweep_trials.csv"),
        pd.read_csv(tmp_path / "s2" / "sweep_trials.csv"),
    )
    import mts_eval.segment.threads as threads

    monkeypatch.setattr(threads, "parallel_layer", lambda: "Intel TBB is not installed")
    calls.clear()
    res = run(*args, tmp_path / "no-tbb", "--threads", "2")
    assert res.exit_code == 0 and not calls
    assert "--threads 2: each capture on one thread: Intel TBB is not installed" in res.output
    pd.testing.assert_frame_equal(
        pd.read_csv(tmp_path / "one" / "trials.csv"),
        pd.read_csv(tmp_path / "no-tbb" / "trials.csv"),
    )


def test_trials_that_start_without_a_target_are_said(small_dataset, tmp_path):
    """A scene whose first view shows no target has nothing to improve, yet both methods
    are scored there (dA 0 for a 3DMTS trial that stops at once) and count in the means
    and pairs: one warning line names them, and run.json keeps it."""
    res = run("replay", small_dataset, "--segmenter", "ground-truth", "--out", tmp_path / "a")
    assert res.exit_code == 0, res.output
    assert "no target in their first view" not in res.output
    blind = "rotated-hsv-gaussian:log_tau=50"  # above every colour's log-likelihood
    res = run("replay", small_dataset, "--segmenter", blind, "--out", tmp_path / "b")
    assert res.exit_code == 0, res.output
    line = "4 trial(s) show no target in their first view (p_0 = 0: t0000-3dmts, "
    assert line in res.output
    warnings = json.loads((tmp_path / "b" / "run.json").read_text())["warnings"]
    assert any(w.startswith(line) for w in warnings)


def test_the_sweeps_replay_command_reproduces_its_best(small_dataset, tmp_path):
    """The command printed to reproduce a sweep's best gave only the swept settings: a
    sweep run at --p-max 0.2 printed a replay without it, which stopped later and gave
    another dA (30 against 20 on the shared dataset), unsaid. Now it states the base
    settings too, and running it gives the sweep's figures."""
    import shlex

    res = run(
        "sweep",
        small_dataset,
        "--segmenter",
        "logged",
        "--p-max",
        "0.2",
        "--queue-init",
        "0",
        "--grid",
        "w1=1,0.8",
        "--out",
        tmp_path / "s",
    )
    assert res.exit_code == 0, res.output
    command = json.loads((tmp_path / "s" / "run.json").read_text())["replay_command"]
    assert "--p-max 0.2 --queue-init 0" in command
    args = shlex.split(command.replace("REPLAY_DIR", str(tmp_path / "r")))[1:]
    res = run(*args)
    assert res.exit_code == 0, res.output
    best = pd.read_csv(tmp_path / "s" / "sweep.csv").iloc[0]
    trials = pd.read_csv(tmp_path / "r" / "trials.csv")
    scored = trials[(trials["method"] == "3dmts") & ~trials["censored"]]
    assert scored["delta_area_pct"].mean() == pytest.approx(best["3dmts_delta_area_pct"])
    assert len(scored) == best["3dmts_n"]


def test_a_weight_swept_alone_sets_the_other_and_a_given_weight_is_kept(small_dataset, tmp_path):
    """``sweep --grid w2=0.1,0.3`` kept each trial's recorded w1 (f = 1.0 p + 0.1 m)
    while the replay command it printed (``--w2 0.1``) takes w1 = 0.9: its best was not
    the replay's. And ``--grid w1=... --w2 0.3`` replaced the given w2 by 1 - w1,
    unsaid. A weight given alone above 1 left the other to the recording (replay) or
    failed on a w2 nobody gave (sweep): now refused, naming it."""
    import shlex

    common = ["--segmenter", "logged", "--p-max", "0.3"]
    res = run("sweep", small_dataset, *common, "--grid", "w2=0.1,0.3", "--out", tmp_path / "s")
    assert res.exit_code == 0, res.output
    rows = pd.read_csv(tmp_path / "s" / "sweep_trials.csv")
    assert set(rows["f_w2"]) == {0.1, 0.3} and set(rows["f_w1"]) == {0.9, 0.7}
    assert (rows["w1"] == rows["f_w1"]).all()  # the table shows the weight the setting set
    command = json.loads((tmp_path / "s" / "run.json").read_text())["replay_command"]
    res = run(*shlex.split(command.replace("REPLAY_DIR", str(tmp_path / "r")))[1:])
    assert res.exit_code == 0, res.output
    best = pd.read_csv(tmp_path / "s" / "sweep.csv").iloc[0]
    trials = pd.read_csv(tmp_path / "r" / "trials.csv")
    scored = trials[(trials["method"] == "3dmts") & ~trials["censored"]]
    assert scored["f_N"].mean() == pytest.approx(best["3dmts_f_N"], abs=1e-12)
    args = ["--grid", "w1=0.5,0.8", "--w2", "0.3", "--out", tmp_path / "s2"]
    res = run("sweep", small_dataset, *common, *args)
    assert res.exit_code == 0, res.output
    rows = pd.read_csv(tmp_path / "s2" / "sweep_trials.csv")
    assert set(rows["f_w2"]) == {0.3} and set(rows["f_w1"]) == {0.5, 0.8}
    args = ["--grid", "eps=1,2", "--w1", "0.8", "--out", tmp_path / "s3"]  # no weight swept
    assert run("sweep", small_dataset, *common, *args).exit_code == 0
    rows = pd.read_csv(tmp_path / "s3" / "sweep_trials.csv")
    assert set(rows["f_w1"]) == {0.8} and set(rows["f_w2"]) == {0.2}
    assert set(rows["w1"]) == {1.0}  # the recorded condition, as replay's trials.csv has it
    for command, more in (("replay", ["--w1", "1.5"]), ("sweep", ["--grid", "w1=0.5,1.5"])):
        res = run(command, small_dataset, *common, *more, "--out", tmp_path / "bad")
        assert res.exit_code == 2 and "w1 1.5 given alone" in res.output, res.output
        assert not (tmp_path / "bad").exists()


def test_the_authors_filter_feeds_the_rule_and_the_images_score(small_dataset, tmp_path):
    """--moving-average gives the gradient and the stop the authors' ROS filter (each
    camera's p from a buffer of zeros: p / 5 at the first step); p_0, p_N and dA stay the
    images' own, as in a replay without it."""
    res = run("replay", small_dataset, "--moving-average", "--out", tmp_path / "a")
    assert res.exit_code == 0, res.output
    assert (
        "as in the run (segmenter 'logged' gives the p it used), moving average for the "
        in res.output
    )
    steps = pd.read_parquet(tmp_path / "a" / "steps.parquet").query("step == 0")
    assert steps["p_ref"].to_numpy() == pytest.approx(steps["p_ref_measured"].to_numpy() / 5)
    res = run("replay", small_dataset, "--out", tmp_path / "b")
    plain = pd.read_csv(tmp_path / "b" / "trials.csv")
    filtered = pd.read_csv(tmp_path / "a" / "trials.csv")
    assert filtered["p_0"].tolist() == plain["p_0"].tolist()


def test_one_weight_given_sets_the_other_as_a_sweep_does(small_dataset, tmp_path):
    """``replay --w1 0.8`` kept each trial's recorded w2 (0 on these trials, 0.2 on a
    trial recorded with w = (0.8, 0.2)), where ``sweep --grid w1=0.8`` takes w2 = 0.2:
    two answers for one setting. Now one weight given sets the other to 1 less it. And
    where m is not weighted (w2 = 0) it is not computed: steps.parquet said m = 0."""
    res = run(
        "replay", small_dataset, "--segmenter", "logged", "--w1", "0.8", "--out", tmp_path / "r"
    )
    assert res.exit_code == 0, res.output
    steps = pd.read_parquet(tmp_path / "r" / "steps.parquet")
    assert steps["m_ref"].abs().max() > 0.01  # m counts: w2 = 0 and 0.2 give other f
    assert steps["f_ref"].to_numpy() == pytest.approx(
        (0.8 * steps["p_ref"] + 0.2 * steps["m_ref"]).to_numpy(), abs=1e-12
    )
    params = json.loads((tmp_path / "r" / "run.json").read_text())["parameters"]
    assert (params["w1"], params["w2"]) == (0.8, 0.2)
    # trials.csv says which weights f_N has, and that they are not the recorded condition's
    trials = pd.read_csv(tmp_path / "r" / "trials.csv")
    assert set(trials["f_w1"]) == {0.8} and set(trials["f_w2"]) == {0.2}
    assert set(trials["w1"]) == {1.0}  # the condition: the weights the run used
    assert "4 trial(s) scored f with w1, w2 = 0.8, 0.2, not their recorded" in res.output
    res = run(
        "sweep", small_dataset, "--segmenter", "logged", "--grid", "w1=0.8", "--out", tmp_path / "s"
    )
    assert res.exit_code == 0, res.output
    best = pd.read_csv(tmp_path / "s" / "sweep.csv").iloc[0]
    trials = pd.read_csv(tmp_path / "r" / "trials.csv")
    scored = trials[(trials["method"] == "3dmts") & ~trials["censored"]]
    assert scored["f_N"].mean() == pytest.approx(best["3dmts_f_N"], abs=1e-12)
    # with w2 = 0, m is not computed: steps.parquet says so (NaN), not m = 0
    res = run("replay", small_dataset, "--segmenter", "logged", "--out", tmp_path / "r0")
    assert res.exit_code == 0, res.output
    assert "scored f with" not in res.output  # the recorded weights: nothing to say
    assert pd.read_parquet(tmp_path / "r0" / "steps.parquet")["m_ref"].isna().all()


def test_files_of_the_settings_are_kept_by_their_full_paths(small_dataset, tmp_path, monkeypatch):
    """run.json kept --geometry arr.toml and a segmenter's model=m.toml as given, and a
    report of the replay folder run from another folder read them from there (the array
    for its plots and .rrd cameras, the model for the masks it draws). Now it keeps the
    files' full paths."""
    from mts_eval.segment.gaussian import GaussianModel

    rows = [[r * 0.03, c * 0.03, 0.01 * (abs(r) + abs(c))] for r in (-1, 0, 1) for c in (-1, 0, 1)]
    (tmp_path / "arr.toml").write_text(
        f"reference_index = 4\nimage_size = [224, 224]\nfov_deg = [60, 60]\noffsets = {rows}\n"
    )
    GaussianModel((64.0, 190.0, 150.0), (64.0, 1600.0, 3600.0), 1).save(tmp_path / "m.toml")
    monkeypatch.chdir(tmp_path)
    seg = "rotated-hsv-gaussian:model=m.toml"
    res = run("replay", small_dataset, "--segmenter", seg, "--geometry", "arr.toml", "--out", "r")
    assert res.exit_code == 0, res.output
    params = json.loads((tmp_path / "r" / "run.json").read_text())["parameters"]
    assert params["geometry"] == str(tmp_path / "arr.toml")
    assert params["segmenter"] == f"rotated-hsv-gaussian:model={tmp_path / 'm.toml'}"
    # and their SHA-256 as replayed (before, nothing told which model made the numbers);
    # a report of the folder keeps those, not the files as they are later
    made = {str(tmp_path / n): digest(tmp_path / n)[1] for n in ("arr.toml", "m.toml")}
    assert json.loads((tmp_path / "r" / "run.json").read_text())["files"] == made
    GaussianModel((70.0, 190.0, 150.0), (64.0, 1600.0, 3600.0), 1).save(tmp_path / "m.toml", True)
    rep = run("report", "r", "--by", "theta", "--max-trial-plots", "0", "--out", "p")
    assert rep.exit_code == 0, rep.output
    assert json.loads((tmp_path / "p" / "run.json").read_text())["files"] == made
    said = f"warning: r: {tmp_path / 'm.toml'} changed or gone since the replay: the numbers"
    line = next(x for x in rep.output.splitlines() if x.startswith(said))
    assert "arr.toml" not in line  # unchanged
    res = run("sweep", small_dataset, "--segmenter", seg, "--grid", "eps=1,2", "--out", "s")
    assert res.exit_code == 0, res.output
    kept = json.loads((tmp_path / "s" / "run.json").read_text())["files"]
    assert kept == {str(tmp_path / "m.toml"): digest(tmp_path / "m.toml")[1]}


def test_a_sweep_grid_name_given_twice_sweeps_both_and_a_value_twice_once(dataset, tmp_path):
    """``--grid eps=1 --grid eps=2,1`` sweeps eps 1 and 2 (the second list replaced the
    first), ``eps=1,1`` is one setting (it ended in a traceback), and tune, whose
    parameters are one dimension each, refuses a name given twice."""
    from mts_eval.errors import MtsError
    from mts_eval.sweep import parse_sweep_grid
    from mts_eval.tune import parse_space

    grid = parse_sweep_grid(["eps=1", "eps=2,1", "gradient=paper", "gradient=relative,paper"])
    assert grid.values == {"eps": [1.0, 2.0], "gradient": ["paper", "relative"]}
    assert parse_sweep_grid(["cameras=all", "cameras=plus;all"]).values == {
        "geometry": ["cameras=all", "cameras=plus"]
    }
    for twice in (["eps=1,2", "eps=3"], ["w1=0.5:1", "w1=0.6,0.7"], ["tau=1:2", "log_tau=0,1"]):
        with pytest.raises(MtsError, match="given twice"):
            parse_space(twice)
    args = ["sweep", dataset, "--segmenter", "logged", "--grid", "eps=1,1"]
    res = run(*args, "--out", tmp_path / "s")
    assert res.exit_code == 0, res.output
    assert pd.read_csv(tmp_path / "s" / "sweep.csv")["eps"].tolist() == [1.0]


def test_a_trial_records_its_replay_settings_weights_and_stop():
    """What a trial's metadata gives replay: the simulator's params that are replay
    settings (others left out), both weights of its condition as recorded (w2 0.3 beside
    w1 0.5 is not 1 - w1), and the recorded run's stop reason."""
    from mts_eval.replay.extract import recorded_params

    meta = {"params": {"eps": 2.0, "sigma": 0.01}, "condition": {"w1": 0.5, "w2": 0.3, "r": 0.06}}
    got = recorded_params({**meta, "stop_reason": "p_max"})
    assert got == {"eps": 2.0, "w1": 0.5, "w2": 0.3, "stop_reason": "p_max"}
    assert recorded_params({"condition": {"w1": None}}) == {}


def test_logged_values_give_the_reference_cameras_centroid():
    """Segmenter 'logged': p of every camera and the reference camera's logged centroid
    (camera 4's of nine), or none where it logged NaN."""
    from mts_eval.model import LoggedValues
    from mts_eval.replay.extract import _logged_p

    step = make_trial(n_steps=1, labels=False).steps[0]
    sizes = np.linspace(0.1, 0.5, 9)
    lv = LoggedValues(pixel_sizes=sizes, centre_x=np.arange(9) * 10.0, centre_y=np.arange(9) + 0.5)
    p, cents = _logged_p(replace(step, logged=lv), 9, 4)
    assert p[:, 0].tolist() == sizes.tolist() and cents == {4: (40.0, 4.5)}
    lv = replace(lv, centre_x=np.where(np.arange(9) == 4, np.nan, 1.0))
    assert _logged_p(replace(step, logged=lv), 9, 4)[1] == {4: None}


def test_a_step_holds_every_camera_the_reference_only_or_none():
    """A step's images: all nine, the reference camera's alone (an end image: the others'
    p are NaN), or none (p_ref from the log). Any other camera alone, or any other gap,
    is one error naming the missing cameras (a lone camera 0 was let through as a lone
    reference camera would be)."""
    from mts_eval.errors import MtsError
    from mts_eval.replay.extract import _camera_p
    from mts_eval.segment import get_segmenter

    seg = get_segmenter("rotated-hsv-gaussian")
    step = make_trial(n_steps=1, labels=False).steps[0]
    p, cents = _camera_p(seg, step, (), 9, 4)
    assert np.isfinite(p).all()
    # the centroid is the reference camera's, not the last segmented camera's
    want, last = (seg.segment(step.image(i).rgb).centroid for i in (4, 8))
    assert cents == {4: want} and want != last
    ref_only = replace(step, images=(step.image(4),))
    p, _ = _camera_p(seg, ref_only, (), 9, 4)
    assert np.isfinite(p[4]).all() and np.isnan(np.delete(p, 4, axis=0)).all()
    for kept in ((0,), (0, 4), tuple(range(8))):
        gap = replace(step, images=tuple(step.image(i) for i in kept))
        missing = sorted(set(range(9)) - set(kept))
        with pytest.raises(MtsError) as err:
            _camera_p(seg, gap, (), 9, 4)
        assert str(err.value) == f"step 0: no image from camera(s) {missing}"


def test_a_failed_trial_names_the_stage_it_failed_in(small_dataset, tmp_path):
    """A batch lists each failed trial with the stage that failed: ``read`` (reading and
    segmenting) or ``evaluate`` (the method, here a geometry of other cameras than the
    recording's), its error naming the recording once."""
    from mts_eval.replay.batch import replay_batch
    from mts_eval.replay.config import ReplayConfig

    four = tmp_path / "four.toml"
    four.write_text(
        "reference_index = 0\nimage_size = [224, 224]\nfov_deg = [60, 60]\n"
        "offsets = [[0,0,0],[0.02,0,0],[0,0.02,0],[0,0,0.02]]\n"
    )
    inputs = expand_inputs([str(small_dataset)])[:2]
    missing = replace(inputs[1], path=tmp_path / "gone.bag")
    config = ReplayConfig(segmenter="ground-truth", geometry=str(four))
    out = replay_batch([inputs[0], missing], None, config)
    assert [f["stage"] for f in out.failed] == ["evaluate", "read"] and out.trials == []
    for f, inp in zip(out.failed, (inputs[0], missing), strict=True):
        assert f["recording"] == str(inp.path) and f["error"].count(str(inp.path)) == 1
    assert "has 4 cameras with reference 0" in out.failed[0]["error"]
