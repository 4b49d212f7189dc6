"""The report's figures: the summary by condition, the trajectories overlaid, per-trial
trajectory + objective, and a thumbnail grid of the start and end views; listed with
their captions for the HTML page."""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
from numpy.typing import NDArray

from mts_eval.errors import MtsError
from mts_eval.importers import TrialInput, open_input
from mts_eval.parallel import Said, parallel_map
from mts_eval.replay import trial_geometry
from mts_eval.report.outputs import rrd_name
from mts_eval.report.plots import condition_plot, overlay_plot, trial_plot

MAX_THUMBNAILS = 24  # trials whose start and end views the page shows
THUMB_WIDTH = 112  # pixels


def _start_end(
    inp: TrialInput, rig: Any, config: Any, by_id: dict[str, dict[Any, Any]]
) -> tuple[str, Any, Any] | None:
    """The trial's id and its reference camera's first and final (step N) images; None
    for a trial the replay has no row of, or without both images. The id is the
    recording's own (its metadata or the manifest), not its file name: a recording
    renamed keeps its thumbnails."""
    src = open_input(inp, rig)
    try:
        t = by_id.get(src.trial_id)
        if t is None:
            return None
        ref = trial_geometry(src.meta, src.rig, config.geometry).ref_index
        start = end = None
        for step in src.steps():
            if step.index == 0:
                start = step.image(ref).rgb
            if step.index == int(t["steps"]):
                end = step.image(ref).rgb
                break
        return None if start is None or end is None else (src.trial_id, start, end)
    finally:
        src.close()


def _jpeg(rgb: NDArray[np.uint8], path: Path) -> None:
    h, w = rgb.shape[:2]
    size = (THUMB_WIDTH, max(1, round(h * THUMB_WIDTH / w)))
    small = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(small, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError(f"{path}: JPEG encoding failed")
    path.write_bytes(buf.tobytes())


def thumbnails(
    out: Path,
    inputs: list[TrialInput],
    rig: Any,
    config: Any,
    trials: pd.DataFrame,
    skip: frozenset[str] = frozenset(),
) -> tuple[str, list[dict[str, str]]]:
    """thumbs/<trial>_start.jpg and _end.jpg for the first MAX_THUMBNAILS trials (in input
    order: both methods of a scene side by side), and their grid as HTML, each captioned
    with the trial's method, dA and stop reason ("" when no trial has both images); and
    the trials that could not be read again (listed: the others go on). The recordings in
    ``skip`` (failed already) are not opened again."""
    from mts_eval.replay import failure

    by_id = {str(t["trial"]): t for t in trials.to_dict("records")}
    cards: list[str] = []
    failed: list[dict[str, str]] = []
    for inp in inputs:
        if len(cards) == MAX_THUMBNAILS:
            break
        if str(inp.path) in skip:
            continue
        try:
            got = _start_end(inp, rig, config, by_id)
        except MtsError as err:
            failed.append(failure(inp.path, "thumbnails", err))
            continue
        if got is None:
            continue
        trial, start, end = got
        t = by_id[trial]
        (out / "thumbs").mkdir(exist_ok=True)
        name = rrd_name(trial).removesuffix(".rrd")
        for kind, rgb in (("start", start), ("end", end)):
            _jpeg(rgb, out / "thumbs" / f"{name}_{kind}.jpg")
        caption = f"{t['method']}, dA {t['delta_area_pct']:.1f}, {t['stop_reason']}"
        cards.append(
            f"<figure><img src='thumbs/{html.escape(name)}_start.jpg' alt='start'>"
            f"<img src='thumbs/{html.escape(name)}_end.jpg' alt='end (step N)'>"
            f"<figcaption><b>{html.escape(trial)}</b><br>{html.escape(caption)}</figcaption>"
            "</figure>"
        )
    if not cards:
        return "", failed
    shown = f"{len(cards)} of {len(trials)} trials" if len(cards) < len(trials) else "all trials"
    return (
        f"<h2>Start and end views</h2><p>The reference camera at step 0 and at the final "
        f"step N ({shown}, in input order).</p><div class='thumbs'>{''.join(cards)}</div>"
    ), failed


def write_figures(
    out: Path,
    trials: pd.DataFrame,
    steps: pd.DataFrame,
    by: str,
    max_trial_plots: int,
    table: pd.DataFrame | None = None,
    errors: pd.DataFrame | None = None,
    jobs: int = 1,
    said: Said | None = None,
) -> list[tuple[str, str]]:
    """Write the PNGs into ``out`` (a fresh folder); returns (name, caption) in page
    order: the paper table and gradient error by condition (when ``table`` is given), the
    trajectories and the per-trial plots (trials with at least one step; drawn on
    ``jobs`` processes, ``said`` told when a worker died and its plots were drawn again)."""
    figures = [
        (
            f"overlay_by_{by}.png",
            f"3DMTS end-effector trajectories relative to their start, by {by}.",
        )
    ]
    overlay_plot(steps, trials, by, out / figures[0][0])
    if table is not None:
        what = "mean dA of both methods with the paired 3DMTS - naive difference"
        if errors is not None:
            what += ", and the array's gradient error against the true gradient"
        figures.insert(0, (f"summary_by_{by}.png", f"By {by}: {what}."))
        condition_plot(table, errors, by, out / figures[0][0])
    moved = trials[trials["steps"] > 0]
    tasks = []
    for trial in list(moved["trial"].astype(str))[:max_trial_plots]:
        name = f"trial_{rrd_name(trial).removesuffix('.rrd')}.png"
        tasks.append((steps[steps["trial"] == trial], trial, out / name))
        figures.append((name, f"{trial}: trajectory and objective."))
    parallel_map(_trial_plot, tasks, jobs, said=said)
    return figures


def _trial_plot(task: tuple[pd.DataFrame, str, Path]) -> None:
    """One trial's plot (``trial_plot``), from its own steps."""
    trial_plot(*task)
