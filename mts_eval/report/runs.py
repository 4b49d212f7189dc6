"""The output folders of ``replay``, ``report`` and ``sweep``, and the .rrd files of
``view``: what each holds, written atomically (see ``outputs.write_dir``)."""

from __future__ import annotations

import html
import json
import os
import shutil
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mts_eval.errors import MtsError, OutputExistsError, first_few
from mts_eval.fileio import atomic_write_text, code_digest, digest
from mts_eval.geometry import OFFSET_TOLERANCE_MM
from mts_eval.importers import TrialInput, expand_inputs
from mts_eval.replay import ReplayConfig, config_dict
from mts_eval.report.outputs import provenance, write_dir, write_json
from mts_eval.report.stats import method_means
from mts_eval.report.tables import (
    COUNT_WARNINGS,
    ERROR_COLUMNS,
    LIMIT_WARNINGS,
    SINGLE_VIEW_COLUMNS,
    condition_values,
    error_display,
    gradient_error_table,
    header_html,
    made_by,
    method_details,
    paper_table,
    plain_html,
    plain_latex,
    plain_markdown,
    single_view_table,
    to_html,
    to_latex,
    to_markdown,
    trials_html,
)

DEFINITIONS = (
    "dA = 100 (p_N - p_0), percentage points of the image; f_N = w1 p_N + w2 m_N at the "
    "final step. Means exclude censored trials. Paired: 3DMTS minus naive on the same scene, "
    "mean with its 95 % Student-t interval; a pair is dropped when either side is "
    "censored; a scene run by one method only (the other's trial failed or is missing) is "
    "unpaired: it counts in that method's mean, in no paired difference; a scene a method "
    "ran more than once is repeated: its trials are averaged, and the scene is one pair."
)


@dataclass
class ReplayRun:
    """A replay's settings, inputs, per-step and per-trial results, and failures."""

    config: ReplayConfig
    inputs: list[TrialInput]
    steps: pd.DataFrame
    trials: pd.DataFrame
    failed: list[dict[str, str]]
    sources: list[Path]  # what the results were computed from (for provenance)
    warnings: list[str] = field(default_factory=list)
    files: dict[str, str] = field(default_factory=dict)  # setting_files, when replayed


def replay_warnings(trials: pd.DataFrame, steps: pd.DataFrame | None = None) -> list[str]:
    """Everything a replay (or sweep, one row per trial and setting) must say about its
    trials: captures dropped or with a pose of another time, values assumed, an eps rule
    that never fired."""
    lines = []
    per_trial = trials.drop_duplicates("trial") if "trial" in trials.columns else trials
    for column, what in COUNT_WARNINGS.items():
        if column in per_trial.columns:
            lines += [
                f"{t}: {int(n)} {what}; see its notes"
                for t, n in zip(per_trial["trial"], per_trial[column], strict=True)
                if n
            ]
    for column, (limit, what) in LIMIT_WARNINGS.items():
        if column in per_trial.columns:
            over = per_trial[per_trial[column].abs() > limit]
            lines += [
                f"{t}: {what.format(v)}; see its notes"
                for t, v in zip(over["trial"], over[column], strict=True)
            ]
    if "p_source" in per_trial.columns:  # p other than the images' or the log's as it is
        counts = per_trial["p_source"].astype(str).value_counts().sort_index()
        lines += [
            f"{n} trial(s) scored on p from the {source}"
            for source, n in counts.items()
            if source not in ("images", "log")
        ]
    if "assumed" in trials.columns:
        lines += assumed_lines(trials.drop_duplicates(["trial", "assumed"]))
    lines += offset_lines(trials) + fk_lines(trials)
    replay = "trial" in trials.columns and trials["trial"].is_unique  # not a sweep's grid
    lines += [*reweighted_lines(trials), *blind_start_lines(trials)] if replay else []
    if "array" in trials.columns and trials["array"].astype(str).str.contains("planar=true").any():
        lines.append(
            "a planar camera subset: its gradient is the least-squares one in the plane its "
            "cameras span (no component across it)"
        )
    fired = [eps_never_fired(trials, steps)]
    if replay:
        fired.append(eps_above_gradient(trials, steps))
    return [*lines, *filter(None, fired)]


def reweighted_lines(trials: pd.DataFrame) -> list[str]:
    """One line when some trials' f used other weights (``f_w1``, ``f_w2``) than the w1,
    w2 of their recorded condition: a table by that condition groups f_N of other weights
    under it."""
    if not {"f_w1", "f_w2", "w1", "w2"} <= set(trials.columns):
        return []
    recorded = trials[["w1", "w2"]].apply(pd.to_numeric, errors="coerce")
    used = trials[["f_w1", "f_w2"]].to_numpy(float)
    other = recorded.notna().all(axis=1).to_numpy() & ~np.isclose(recorded.to_numpy(), used).all(1)
    if not other.any():
        return []
    w = ", ".join(sorted({f"{a:g}, {b:g}" for a, b in used[other]}))
    return [
        f"{int(other.sum())} trial(s) scored f with w1, w2 = {w}, not their recorded "
        "condition's (f_w1, f_w2 in trials.csv): a table by w, w1 or w2 groups them by the "
        "recorded weights"
    ]


def blind_start_lines(trials: pd.DataFrame) -> list[str]:
    """One line when some trials' first view shows no target (p_0 = 0): 3DMTS stops there
    at once (``no_target``) and neither method has a view to improve, yet each is scored
    (dA = 100 p_N) and counts in every mean and pair."""
    if "p_0" not in trials.columns:
        return []
    blind = trials.loc[trials["p_0"].astype(float) == 0, "trial"].astype(str).tolist()
    if not blind:
        return []
    return [
        f"{len(blind)} trial(s) show no target in their first view (p_0 = 0: "
        f"{first_few(blind)}); "
        "they are scored, dA = 100 p_N, and count in every mean and pair"
    ]


FK_TOLERANCE_MM = 5.0  # the robot's kinematics this far from the recorded motion: said


def fk_lines(trials: pd.DataFrame) -> list[str]:
    """One line when the rig's robot, at the recorded joints, moves the reference camera
    otherwise than the recorded pose does (``fk_error_mm`` above FK_TOLERANCE_MM) in
    trials whose f weighs m(q) (``f_w2`` > 0): m is computed on that robot."""
    if not {"fk_error_mm", "f_w2"} <= set(trials.columns):
        return []
    off = trials[(trials["fk_error_mm"] > FK_TOLERANCE_MM) & (trials["f_w2"] > 0)]
    if off.empty:  # (a sweep: any of a trial's settings that weighs m)
        return []
    return [
        f"{off['trial'].nunique()} trial(s): the rig's robot, at the recorded joints, moves "
        f"the reference camera up to {off['fk_error_mm'].max():.1f} mm from where the recorded "
        "pose does (fk_error_mm), and m(q), computed on it, weighs in f: a wrong URDF, "
        "robot_frame or joint unit?"
    ]


def offset_lines(trials: pd.DataFrame) -> list[str]:
    """One line per array whose offsets differ from where the recordings' tf puts the
    cameras (``offset_error_mm`` above OFFSET_TOLERANCE_MM)."""
    if "offset_error_mm" not in trials.columns:
        return []
    off = trials[trials["offset_error_mm"] > OFFSET_TOLERANCE_MM]
    return [
        f"{grp['trial'].nunique()} trial(s): the recordings' tf puts the cameras up to "
        f"{grp['offset_error_mm'].max():.1f} mm from the offsets of array {array}, which the "
        "gradient uses (offset_error_mm)"
        for array, grp in off.groupby("array", sort=True)
    ]


def assumed_lines(trials: pd.DataFrame) -> list[str]:
    """One line per distinct set of values the replay assumed (the trials recorded none
    and no setting gave them), with how many trials it concerns."""
    if "assumed" not in trials.columns:
        return []
    groups = trials["assumed"].fillna("").astype(str)
    return [
        f"{int((groups == a).sum())} trial(s): assumed {a} (recorded nowhere; set them in "
        "the manifest, the recording or by option)"
        for a in sorted(set(groups) - {""})
    ]


def eps_above_gradient(trials: pd.DataFrame, steps: pd.DataFrame | None = None) -> str | None:
    """A warning when the eps rule stopped 3DMTS trials whose |grad f| was at or below
    eps at every step (``eps_above_gradient``): each stopped as soon as its window let it,
    so their steps count the window, not a gradient that fell."""
    if "eps_above_gradient" not in trials.columns:
        return None
    mts = trials[trials["method"] == "3dmts"]
    hit = mts[mts["eps_above_gradient"].astype(bool)]
    if not len(hit):
        return None
    text = (
        f"the eps rule stopped {len(hit)} of {len(mts)} 3DMTS trial(s) whose |grad f| never "
        "exceeded eps: they stopped as soon as the stopping window let them"
    )
    if steps is not None and len(steps) and "grad_norm" in steps.columns:
        norms = steps.loc[steps["trial"].isin(hit["trial"]), "grad_norm"]
        text += f" (median |grad f| {norms.median():.3g})"
    return text + "; eps may be far above the gradient scale of this form"


def eps_never_fired(trials: pd.DataFrame, steps: pd.DataFrame | None = None) -> str | None:
    """A warning when the eps rule stopped no 3DMTS trial of a run (eps far below the
    gradient norms the run saw), with the median |grad f| of its 3DMTS steps."""
    mts = trials[trials["method"] == "3dmts"] if len(trials) else trials
    if not len(mts) or (mts["stop_reason"] == "gradient").any():
        return None
    n = mts["trial"].nunique()
    why = ", ".join(f"{r} {k}" for r, k in mts["stop_reason"].value_counts().items())
    runs = "they ended" if len(mts) == n else f"their {len(mts)} runs at the settings ended"
    text = f"the eps rule stopped none of {n} 3DMTS trial(s) ({runs}: {why})"
    if steps is not None and len(steps) and "grad_norm" in steps.columns:
        norms = steps.loc[steps["method"] == "3dmts", "grad_norm"].dropna()
        if len(norms):
            text += (
                f"; median |grad f| {norms.median():.3g}: eps may be far below the gradient scale"
            )
    return text


def is_replay_dir(path: Path) -> bool:
    return (path / "run.json").exists() and (path / "trials.csv").exists()


def load_replay_dir(
    path: Path, trust_pickle: bool = False, said: Callable[[str], None] | None = None
) -> ReplayRun:
    """A folder written by ``write_replay_dir`` (``trust_pickle``: its inputs may be
    .pickle files, read again for plots and .rrd files). Replayed by other code than
    this (or by code its run.json does not name), or with setting files that have changed
    since, it says so: each line is told to ``said`` and kept with the run's warnings."""
    try:
        doc = json.loads((path / "run.json").read_text())
        fields = ReplayConfig.__dataclass_fields__
        config = ReplayConfig(**{k: v for k, v in doc["parameters"].items() if k in fields})
        sources = [i["path"] for i in doc["inputs"]]
        steps_file = path / "steps.parquet"
        steps = pd.read_parquet(steps_file) if steps_file.exists() else pd.DataFrame()
        trials = pd.read_csv(path / "trials.csv")
    except MtsError as err:
        raise MtsError(f"replay folder {path}: {err}") from None
    except Exception as err:  # noqa: BLE001 - a damaged file of the folder is one line
        raise MtsError(f"replay folder {path}: unreadable: {type(err).__name__}: {err}") from None
    if trials.empty:
        raise MtsError(f"replay folder {path}: trials.csv holds no trials")
    if "trial_inputs" in doc:  # as replayed: the manifest's ids, conditions and rig kept
        inputs = [
            TrialInput(
                Path(d["path"]),
                d["overrides"],
                d["rig"],
                trust_pickle,
                d["dataset"],
                d.get("sha256"),
            )
            for d in doc["trial_inputs"]
        ]
    else:  # written before run.json kept them
        inputs = expand_inputs(sources, trust_pickle)
    files = [path / "run.json", path / "trials.csv", steps_file]
    warned = list(doc.get("warnings", []))
    failed, named = doc.get("failed", []), doc.get("files", {})
    for line in filter(None, [other_code(path, doc.get("code")), changed_files(path, named)]):
        warned.append(line)
        if said is not None:
            said(line)
    return ReplayRun(config, inputs, steps, trials, failed, files, warned, named)


def changed_files(path: Path, files: dict[str, str]) -> str | None:
    """What to say when files a replay folder's settings name (``files``: their SHA-256
    as replayed) have changed or gone since, or None."""
    changed = [f for f, sha in files.items() if not Path(f).is_file() or digest(Path(f))[1] != sha]
    if not changed:
        return None
    return (
        f"{path}: {', '.join(changed)} changed or gone since the replay: the numbers are "
        "the replay's, what is drawn or re-read with these files (masks, .rrd files, "
        "training images) is theirs as they are now"
    )


def other_code(path: Path, replayed_by: str | None) -> str | None:
    """What to say when a replay folder's numbers were computed by other code than the
    one reading them now (``replayed_by``: the SHA-256 of mts-eval's files its run.json
    records), or None when the code is the same."""
    now = code_digest()
    if replayed_by == now:
        return None
    who = (
        f"other mts-eval code (files SHA-256 {replayed_by[:12]}...)"
        if replayed_by
        else "mts-eval code its run.json does not name (written before run.json recorded it)"
    )
    return (
        f"{path} was replayed by {who}; its per-trial numbers are that code's, the tables "
        f"this code's ({now[:12]}...): replay the recordings to compute them all anew"
    )


def write_replay_dir(out: Path, run: ReplayRun, force: bool) -> None:
    """steps.parquet, trials.csv and run.json (settings, versions, input hashes)."""

    def fill(tmp: Path) -> None:
        if len(run.steps):
            run.steps.to_parquet(tmp / "steps.parquet", index=False)
        run.trials.to_csv(tmp / "trials.csv", index=False)
        write_failures(tmp, run.failed)
        meta = provenance(config_dict(run.config), run.sources)
        doc = {**meta, "files": run.files, "failed": run.failed, "warnings": run.warnings}
        hashed = {str(f["path"]): f["sha256"] for f in meta["inputs"]}  # each recording's
        trial_inputs = [_input_doc(i, hashed.get(str(i.path))) for i in run.inputs]
        write_json(tmp / "run.json", {**doc, "trial_inputs": trial_inputs})

    write_dir(out, force, fill)


def _input_doc(inp: TrialInput, sha256: str | None) -> dict[str, Any]:
    """A trial input as run.json keeps it: absolute paths, so that the folder is read
    back from anywhere with the manifest's ids, conditions and rig, and the SHA-256 it had
    when replayed, so that it is re-read (for plots, .rrd files, training data) only while
    it is still that recording."""
    rig = inp.rig
    if rig is not None and rig.endswith(".toml"):
        rig = str(Path(rig).resolve())
    return {
        "path": str(inp.path.resolve()),
        "overrides": inp.overrides,
        "rig": rig,
        "dataset": inp.dataset,
        "sha256": sha256,
    }


FAILURE_COLUMNS = ["recording", "stage", "error"]


def write_failures(folder: Path, failed: list[dict[str, str]], force: bool = False) -> None:
    """failures.csv: one row per trial that could not be used (recording, stage, error);
    absent when none failed."""
    if failed:
        text = pd.DataFrame(failed, columns=FAILURE_COLUMNS).to_csv(index=False)
        atomic_write_text(folder / "failures.csv", text, force)


def failed_paths(failed: list[dict[str, str]]) -> frozenset[str]:
    return frozenset(f["recording"] for f in failed)


def summary_text(trials: pd.DataFrame) -> str:
    """Trials replayed and censored; per method mean delta-A, f_N and steps."""
    lines = [
        f"{len(trials)} trials replayed, {int(trials['censored'].sum())} censored "
        "(excluded from means)"
    ]
    for method, m in method_means(trials).items():
        if m["n"]:
            lines.append(
                f"  {method:6s} n={m['n']:3d}  mean delta-A {m['delta_area_pct']:7.2f} %"
                f"  mean f_N {m['f_N']:.3f}  mean steps {m['steps']:.1f}"
            )
    return "\n".join(lines)


def write_report(
    out: Path,
    run: ReplayRun,
    rig: Any,
    by: str,
    force: bool,
    with_rerun: bool = False,
    max_trial_plots: int = 40,
    raw_images: bool = False,
    jobs: int = 1,
) -> str:
    """The paper-style table (md, csv, tex, html with the plots), trials.csv, plots,
    optionally one .rrd per trial, and run.json; the per-trial plots and .rrd files are
    made on ``jobs`` processes. Returns the table as Markdown (the files also list the
    failed trials and the warnings below it)."""
    if run.trials.empty:
        raise MtsError(f"no trial could be replayed ({len(run.failed)} failed); nothing written")
    if by in run.trials.columns:  # one type, so that equal values are one group
        run.trials[by] = condition_values(run.trials[by])
    table = paper_table(run.trials, by)
    details = method_details(run.trials, by)
    setting = {"segmenter": run.config.segmenter}
    errors = gradient_error_table(run.steps, run.trials, by, setting) if len(run.steps) else None
    sections: list[tuple[str, pd.DataFrame, dict[str, str]]] = [("Per method", details, {})]
    single = single_view_table(run.trials, by)
    if single is not None:
        sections.append(("Single view against the array", single, SINGLE_VIEW_COLUMNS))
    if errors is not None:
        heading = "Gradient error: angle to the true gradient"
        sections.append((heading, error_display(errors), ERROR_COLUMNS))
    rest = "\n" + DEFINITIONS + "\n"
    rest += "".join(f"\n### {t}\n\n" + plain_markdown(d, n) for t, d, n in sections)
    main = to_markdown(table, by)

    def fill(tmp: Path) -> None:
        from mts_eval.report.figures import thumbnails, write_figures
        from mts_eval.report.rerun_view import trial_rrds

        said = run.warnings.append  # a worker's death while plotting or writing .rrd files
        figures = write_figures(
            tmp, run.trials, run.steps, by, max_trial_plots, table, errors, jobs, said
        )
        shown = [
            f"<figure><img src='{f}' style='max-width:100%'><figcaption>{html.escape(c)}"
            "</figcaption></figure>"
            for f, c in figures
        ]
        per_trial = sum(f.startswith("trial_") for f, _ in figures)
        imgs = "<h2>Figures</h2>" + "".join(shown[: len(shown) - per_trial])
        trial_imgs = "<h2>Per trial</h2>" + "".join(shown[len(shown) - per_trial :])
        skip = failed_paths(run.failed)
        thumbs, unread = thumbnails(tmp, run.inputs, rig, run.config, run.trials, skip)
        run.failed += unread
        meta = provenance({**config_dict(run.config), "by": by}, run.sources)
        extra = f"<p>{DEFINITIONS}</p>" + "".join(
            f"<h2>{t}</h2>" + plain_html(d, n) for t, d, n in sections
        )
        table.to_csv(tmp / "table.csv", index=False)
        details.to_csv(tmp / "details.csv", index=False)
        if errors is not None:
            errors.to_csv(tmp / "gradient_error.csv", index=False)
        tex = to_latex(table, by) + "".join(
            f"\n% {t}\n" + plain_latex(d, n) for t, d, n in sections
        )
        run.trials.to_csv(tmp / "trials.csv", index=False)
        if with_rerun:
            skip = failed_paths(run.failed)  # and where thumbnails failed
            run.failed += trial_rrds(
                run.inputs,
                rig,
                run.steps,
                run.config,
                tmp / "rrd",
                None,
                skip,
                run.trials,
                raw_images,
                jobs,
                said,
            )[1]
        fail_md, fail_html, fail_tex = failure_sections(run.failed, run.warnings)
        made = made_by(meta)  # failures right below the table, how it was made at the end
        (tmp / "table.md").write_text(main + fail_md + rest + f"\n{made}\n")
        (tmp / "table.tex").write_text(tex + fail_tex + f"\n% {made}\n")
        rrds = {p.name for p in (tmp / "rrd").glob("*.rrd")} if with_rerun else set()
        page = fail_html + extra + imgs + thumbs + trials_html(run.trials, by, rrds)
        page += trial_imgs if per_trial else ""
        title = f"3DMTS vs naive by {by}"
        (tmp / "table.html").write_text(to_html(table, by, title, page, header_html(meta)))
        write_failures(tmp, run.failed)
        doc = {**meta, "files": run.files, "failed": run.failed, "warnings": run.warnings}
        write_json(tmp / "run.json", doc)

    write_dir(out, force, fill)
    return main + rest  # the console has had the failures and warnings as lines of their own


FAILED_TITLE = "Failed trials (in none of these numbers; at stage rerun only the .rrd is missing)"


def failure_sections(
    failed: list[dict[str, str]], warnings: list[str] | None = None
) -> tuple[str, str, str]:
    """The trials that failed and the warnings, as Markdown and HTML sections and LaTeX
    comments (an error line may hold any character), so that a table copied from the
    report says what it left out and what it assumed; empty strings when there are none."""
    md = page = tex = ""
    if failed:
        rows = pd.DataFrame(failed, columns=FAILURE_COLUMNS)
        md = f"\n### {FAILED_TITLE}\n\n" + plain_markdown(rows.replace(r"\|", "/", regex=True), {})
        page = f"<h2>{html.escape(FAILED_TITLE)}</h2>" + plain_html(rows, {})
        tex = f"\n% {FAILED_TITLE}\n" + "".join(
            f"% {' '.join(f'{r.recording}: {r.stage}: {r.error}'.split())}\n"
            for r in rows.itertuples()
        )
    if warnings:
        md += "\n### Warnings\n\n" + "".join(f"- {w}\n" for w in warnings)
        page += "<h2>Warnings</h2><ul>" + "".join(f"<li>{html.escape(w)}</li>" for w in warnings)
        page += "</ul>"
        tex += "\n% Warnings\n" + "".join(f"% {' '.join(w.split())}\n" for w in warnings)
    return md, page, tex


def write_calibration(
    out: Path,
    scenes: int,
    seed: int,
    jobs: int,
    options: list[str],
    params: dict[str, Any],
    force: bool,
    progress: Any = None,
    said: Any = None,
) -> str:
    """Run the calibration study into ``out``: calibration.md/.csv (one row per option),
    runs.csv (every run's summary) and run.json. Returns the table as Markdown.
    ``said``: ``run_calibration``'s."""
    if out.exists() and not force:
        raise OutputExistsError(out)
    from mts_eval.sim.calibrate import calibration_table, run_calibration

    runs = run_calibration(scenes, seed, jobs, options or None, progress, said)
    table = calibration_table(runs)
    md = (
        plain_markdown(table.drop(columns=["about"]), {})
        + "\n"
        + "\n".join(f"- {r.option}: {r.about}" for r in table.itertuples())
        + "\n"
    )

    def fill(tmp: Path) -> None:
        (tmp / "calibration.md").write_text(md)
        table.to_csv(tmp / "calibration.csv", index=False)
        runs.to_csv(tmp / "runs.csv", index=False)
        write_json(tmp / "run.json", provenance(params, []))

    write_dir(out, force, fill)
    return md


def write_sweep(
    out: Path,
    rows: pd.DataFrame,
    summary: pd.DataFrame,
    params: dict[str, Any],
    inputs: list[TrialInput],
    failed: list[dict[str, str]],
    best: pd.Series | None,
    force: bool,
    warnings: list[str] | None = None,
    extra: dict[str, Any] | None = None,
    page: tuple[str, list[str], list[str], pd.DataFrame] | None = None,
    study: pd.DataFrame | None = None,
) -> None:
    """sweep_trials.csv (one row per trial and setting), sweep.csv (per setting, ranked),
    run.json with the best setting (and ``extra``: inert parameters, the command), and
    with ``page`` (metric, swept parameters, summary lines, the table to show) sweep.png
    and sweep.html. With ``study`` (one row per Optuna trial) the files of ``tune``:
    tune_trials.csv, tune.csv, study.csv, tune.png and tune.html."""
    kind = "sweep" if study is None else "tune"

    def fill(tmp: Path) -> None:
        rows.to_csv(tmp / f"{kind}_trials.csv", index=False)
        summary.to_csv(tmp / f"{kind}.csv", index=False)
        if study is not None:
            study.to_csv(tmp / "study.csv", index=False)
        meta = provenance(params, [i.path for i in inputs])
        if page is not None and "rank" in summary:
            _sweep_page(tmp, summary, *page, warnings or [], study, failed, header_html(meta))
        write_failures(tmp, failed)
        best_doc = None if best is None else best.to_dict()
        doc = {**meta, "failed": failed, "best": best_doc, "warnings": warnings or []}
        doc |= extra or {}
        write_json(tmp / "run.json", doc)

    write_dir(out, force, fill)


def write_export(
    out: Path,
    run: ReplayRun,
    rig: Any,
    fractions: tuple[float, float, float],
    seed: int,
    formats: tuple[str, ...],
    force: bool,
) -> pd.DataFrame:
    """Training examples into ``out``: data/<split>.parquet and/or MTSdataset.mat, the
    dataset card README.md, run.json (and failures.csv). Returns the examples' table
    without the images."""
    from mts_eval.report import export

    table = export.examples(run, rig, fractions, seed)

    def fill(tmp: Path) -> None:
        files = export.write_parquet(table, tmp / "data") if "parquet" in formats else []
        if "mat" in formats:
            export.write_mat(table, tmp / "MTSdataset.mat")
            files.append("MTSdataset.mat")
        command = ["mts-eval", *sys.argv[1:]]
        left_out, _, _ = failure_sections(run.failed, run.warnings)
        params = {**config_dict(run.config), "split": list(fractions), "seed": seed}
        meta = provenance({**params, "formats": list(formats)}, run.sources)
        text = export.card(table, files, command, meta["code"]) + left_out
        (tmp / "README.md").write_text(text)
        write_failures(tmp, run.failed)
        doc = {**meta, "files": run.files, "failed": run.failed, "warnings": run.warnings}
        write_json(tmp / "run.json", doc)

    write_dir(out, force, fill)
    return table.drop(columns=["image"])


def _sweep_page(
    tmp: Path,
    summary: pd.DataFrame,
    by: str,
    swept: list[str],
    lines: list[str],
    shown: pd.DataFrame,
    warnings: list[str],
    study: pd.DataFrame | None = None,
    failed: list[dict[str, str]] | None = None,
    header: str = "",
) -> None:
    """sweep.html: how it was made (``header``: the command, settings, versions and code),
    what the sweep found (best setting, ties, the replay command, the warnings, the trials
    that failed), sweep.png and the ranked table; for a tune, tune.html with tune.png (the
    objective per Optuna trial and against each parameter)."""
    from mts_eval.report.plots import sweep_plot, tune_plot
    from mts_eval.sweep import LOWER_IS_BETTER

    kind, image = ("sweep" if study is None else "tune"), ""
    if study is not None:
        tune_plot(study, swept, by, by in LOWER_IS_BETTER, tmp / "tune.png")
    elif swept:
        sweep_plot(summary, swept, by, by in LOWER_IS_BETTER, tmp / "sweep.png")
    if study is not None or swept:
        image = f"<img src='{kind}.png' style='max-width:100%'>"
    notes = "".join(f"<p>{html.escape(t)}</p>" for t in lines)
    notes += "".join(f"<p><i>warning: {html.escape(w)}</i></p>" for w in warnings)
    notes += failure_sections(failed or [])[1]
    (tmp / f"{kind}.html").write_text(
        f"<!doctype html><html><head><meta charset='utf-8'><title>{kind}</title><style>"
        "table{border-collapse:collapse}td,th{border:1px solid #999;padding:3px 6px}"
        f"</style></head><body><h1>{kind.capitalize()}: 3DMTS {html.escape(by)}</h1>"
        f"{header}{notes}{image}"
        f"{shown.to_html(index=False, float_format=lambda v: f'{v:.4g}')}</body></html>\n"
    )


def save_rrds(
    run: ReplayRun,
    rig: Any,
    save: Path | None,
    trial_id: str | None,
    force: bool,
    raw_images: bool = False,
    jobs: int = 1,
) -> tuple[list[Path], list[dict[str, str]]]:
    """The .rrd of every trial that replayed (on ``jobs`` processes): into the folder
    ``save`` (written whole, then renamed into place, with failures.csv when some failed),
    or into a new temporary folder when None; when ``save`` ends in .rrd, the one trial's
    recording there. Returns the files written and the failures (the replay's and the
    recordings')."""
    one_file = save is not None and save.suffix == ".rrd"
    if save is not None and save.exists() and not force:
        raise OutputExistsError(save)
    if one_file and trial_id is None and len(run.inputs) > 1:
        raise MtsError(
            f"{len(run.inputs)} trials for one .rrd file: name one trial, or save a folder"
        )
    failed = list(run.failed)

    def fill(tmp: Path) -> list[Path]:
        from mts_eval.report.rerun_view import trial_rrds

        files, bad = trial_rrds(
            run.inputs,
            rig,
            run.steps,
            run.config,
            tmp,
            trial_id,
            failed_paths(failed),
            run.trials,
            raw_images,
            jobs,
            run.warnings.append,
        )
        failed.extend(bad)
        if not files:
            raise MtsError(
                f"no trial {trial_id!r} among {len(run.inputs)} trial(s)"
                if trial_id is not None and not failed
                else f"no trial could be viewed ({len(failed)} failed); nothing written"
            )
        write_failures(tmp, failed)
        return files

    if save is None:
        tmp = Path(tempfile.mkdtemp(prefix=".mts-eval-view-"))
        return fill(tmp), failed
    if one_file:
        save.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{save.name}.", dir=save.parent))
        try:
            os.replace(fill(tmp)[0], save)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        return [save], failed
    names: list[str] = []
    write_dir(save, force, lambda tmp: names.extend(f.name for f in fill(tmp)))
    return [save / n for n in names], failed
