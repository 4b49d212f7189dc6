"""The report's figures: per-trial trajectory + objective, the overlay by condition, and
start / end images of both methods; listed for the HTML page."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd

from mts_eval.importers import TrialInput, open_input
from mts_eval.replay import trial_geometry
from mts_eval.report.plots import condition_plot, overlay_plot, start_end_plot, trial_plot

START_END_ROWS = 8


def _start_end(inp: TrialInput, rig: Any, config: Any, n_final: int) -> tuple[str, Any, Any]:
    src = open_input(inp, rig)
    try:
        ref = trial_geometry(src.meta, src.rig, config.geometry).ref_index
        start = end = None
        for step in src.steps():
            if step.index == 0:
                start = step.image(ref).rgb
            if step.index == n_final:
                end = step.image(ref).rgb
                break
        return src.trial_id, start, end
    finally:
        src.close()


def write_figures(
    out: Path,
    inputs: list[TrialInput],
    rig: Any,
    config: Any,
    trials: pd.DataFrame,
    steps: pd.DataFrame,
    by: str,
    max_trial_plots: int,
    table: pd.DataFrame | None = None,
    errors: pd.DataFrame | None = None,
) -> list[str]:
    """Write the PNGs into ``out`` (a fresh folder); returns their names in page order:
    the paper table and gradient error by condition (when ``table`` is given), the
    trajectories, start/end views and per-trial plots."""
    names = [f"overlay_by_{by}.png"]
    overlay_plot(steps, trials, by, out / names[0])
    if table is not None:
        names.insert(0, f"summary_by_{by}.png")
        condition_plot(table, errors, by, out / names[0])
    by_id = {str(t["trial"]): int(t["steps"]) for _, t in trials.iterrows()}
    chosen = []
    for inp in inputs:  # pairs of the same scene first: both methods side by side
        stem = inp.overrides.get("trial_id", inp.path.stem)
        if stem in by_id and len(chosen) < 2 * (START_END_ROWS // 2):
            chosen.append(inp)
    pairs = [
        _start_end(inp, rig, config, by_id[inp.overrides.get("trial_id", inp.path.stem)])
        for inp in chosen
    ]
    pairs = [p for p in pairs if p[1] is not None and p[2] is not None]
    if pairs:
        start_end_plot(pairs, out / "start_end.png")
        names.append("start_end.png")
    for trial in list(by_id)[:max_trial_plots]:
        name = f"trial_{trial}.png"
        trial_plot(steps, trial, out / name)
        names.append(name)
    return names
