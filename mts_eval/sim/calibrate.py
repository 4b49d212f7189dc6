"""The calibration study: which modelling choice explains the gap to the paper's Table II.

Each option is the ``authors-vrep`` grid with one setting changed (or our own loop). The
same scenes run under every option, each scene at both noise levels (the same seed, so the
noise draws are common and the sigma effect is a paired difference), both methods. Per
option: mean dA of each method, 3DMTS p_N, the share of 3DMTS runs ended by each stop
reason, and the paired sigma effect (dA at the lowest sigma minus at the highest, same
scene) with its 95 % Student-t interval.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import pandas as pd

from mts_eval.errors import MtsError
from mts_eval.parallel import Said, parallel_map
from mts_eval.report.stats import mean_ci
from mts_eval.sim.run import grid_specs, load_grid, simulate_trial

OURS = {"centring": "full", "naive_move": "standoff", "noise": "clipped", "final_move": False}
# option name -> (what it changes, grid overrides, segmenter of the controllers)
OPTIONS: dict[str, tuple[str, dict[str, Any], str]] = {
    "authors": ("the authors' loop as their code ran it (authors-vrep)", {}, "ground-truth"),
    "ours": (
        "our loop: full centring, stand-off move, clipped noise, no final move, queue 50",
        {**OURS, "queue_init": 50.0},
        "ground-truth",
    ),
    "full-centring": (
        "authors, but centring by the full angle",
        {"centring": "full"},
        "ground-truth",
    ),
    "standoff-naive": (
        "authors, but the naive move stops 0.15 m short along the ray",
        {"naive_move": "standoff"},
        "ground-truth",
    ),
    "clipped-noise": (
        "authors, but noise clipped to [0, 1] and added when p_ref = 0",
        {"noise": "clipped"},
        "ground-truth",
    ),
    "no-final-move": (
        "authors, but no move after the measurement that stops",
        {"final_move": False},
        "ground-truth",
    ),
    "image-224": (
        "authors, but 224 x 224 images",
        {"geometry": "sphere:r={r},polar=30"},
        "ground-truth",
    ),
    "eps-5": (
        "authors, eps = 5 (inside the observed |grad f| range)",
        {"eps": 5.0},
        "ground-truth",
    ),
    "paper-gradient": (
        "authors, the paper's absolute differences (eq. 5), alpha 0.001, eps 1.5",
        {"gradient": "paper"},
        "ground-truth",
    ),
    "hsv-threshold": (
        "authors, controllers segment with the authors' HSV pipeline (500 px blob)",
        {},
        "hsv-threshold",
    ),
}
STOPS = ("gradient", "p_max", "k_max", "unreachable", "no_target")


def calibration_specs(grid: dict[str, Any], scenes: int, seed: int) -> list[Any]:
    """``scenes`` factorial draws of the grid without sigma, each at every sigma (same
    seed, so the pair shares its scene and its noise draws)."""
    sigmas = list(grid["sigma"])
    base = grid_specs({**grid, "sigma": sigmas[:1]}, scenes, seed)
    return [
        replace(s, index=k * len(sigmas) + i, sigma=float(sig))
        for k, s in enumerate(base)
        for i, sig in enumerate(sigmas)
    ]


def _summary(args: tuple[Any, str, str]) -> dict[str, Any]:
    spec, method, segmenter = args
    _, meta = simulate_trial(spec, method, segmenter)
    return meta["summary"]


def run_calibration(
    scenes: int,
    seed: int,
    jobs: int,
    options: list[str] | None = None,
    progress: Callable[[int, int], None] | None = None,
    said: Said | None = None,
) -> pd.DataFrame:
    """Every option's runs: one row per (option, scene, sigma, method) summary. ``said``:
    ``parallel_map``'s (runs done again after a worker process died)."""
    if scenes < 1:
        raise MtsError(f"scenes must be at least 1, got {scenes}")
    names = options or list(OPTIONS)
    unknown = [n for n in names if n not in OPTIONS]
    if unknown:
        raise MtsError(f"unknown calibration option(s) {unknown}; known: {', '.join(OPTIONS)}")
    tasks, labels = [], []
    for name in names:
        _, over, segmenter = OPTIONS[name]
        # no true gradient: the study needs only the closed-loop outcomes
        grid = {**load_grid("authors-vrep"), "truth_h": 0.0, **over}
        for spec in calibration_specs(grid, scenes, seed):
            for method in ("3dmts", "naive"):
                tasks.append((spec, method, segmenter))
                labels.append(name)
    rows = parallel_map(_summary, tasks, jobs, progress=progress, said=said)
    return pd.DataFrame([{"option": n, **r} for n, r in zip(labels, rows, strict=True)])


def calibration_table(runs: pd.DataFrame) -> pd.DataFrame:
    """One row per option (see the module docstring)."""
    out = []
    for name, g in runs.groupby("option", sort=False):
        mts, naive = g[g["method"] == "3dmts"], g[g["method"] == "naive"]
        row: dict[str, Any] = {
            "option": name,
            "about": OPTIONS[str(name)][0],
            "scenes": int(mts["scene"].nunique() // max(mts["sigma"].nunique(), 1)),
            "naive_dA": naive["delta_area_pct"].mean(),
            "3dmts_dA": mts["delta_area_pct"].mean(),
            "3dmts_p_N": mts["p_N"].mean(),
            "3dmts_steps": mts["steps"].mean(),
        }
        for reason in STOPS:
            row[f"stop_{reason}"] = float((mts["stop_reason"] == reason).mean())
        lo_s, hi_s = mts["sigma"].min(), mts["sigma"].max()
        pair = mts.assign(base=mts["scene"] // mts["sigma"].nunique()).pivot_table(
            index="base", columns="sigma", values="delta_area_pct"
        )
        diffs = (pair[lo_s] - pair[hi_s]).dropna() if lo_s != hi_s else pd.Series(dtype=float)
        mean, lo, hi = mean_ci(diffs.to_numpy())
        row.update(sigma_effect=mean, sigma_effect_lo=lo, sigma_effect_hi=hi)
        out.append(row)
    return pd.DataFrame(out)
