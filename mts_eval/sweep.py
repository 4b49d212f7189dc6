"""Parameter sweeps over a dataset: every trial is read and segmented once per
(segmenter, geometry); every threshold comes from one level lookup per image; weights,
gradient forms and stopping rules are recombined from the same per-camera p and m.

Grid syntax (one ``--grid`` per parameter): ``tau=1e-9,1e-8`` or ``log_tau=-30:-10:16``
(rotated-hsv-gaussian thresholds), ``w1=0.8,1.0`` (w2 = 1 - w1 unless a w2 grid is given),
``w2=...``, ``eps=...``, ``p_max=...``, ``k_max=...``, ``gradient=paper,relative``,
``geometry=harvey-2019;sphere:r=0.06`` and ``segmenter=a;b`` (semicolons, since specs hold
commas).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from mts_eval.errors import MtsError
from mts_eval.importers import RigProfile, TrialInput
from mts_eval.registry import parse_grid
from mts_eval.replay import LOGGED, ReplayConfig, evaluate, extract, failure, parallel_map
from mts_eval.segment import get_segmenter
from mts_eval.segment.gaussian import RotatedHsvGaussian

NUMERIC = ("w1", "w2", "eps", "p_max", "k_max")
TEXT = ("gradient", "geometry", "segmenter")


@dataclass(frozen=True)
class SweepGrid:
    """The parsed grid: log thresholds and the value lists of every other parameter."""

    log_taus: tuple[float, ...]
    values: dict[str, list[Any]]

    def settings(self) -> list[dict[str, Any]]:
        """Every combination of the non-threshold, non-segmentation parameters."""
        keys = [k for k in (*NUMERIC, "gradient") if k in self.values]
        combos = itertools.product(*(self.values[k] for k in keys))
        out = []
        for combo in combos:
            s = dict(zip(keys, combo, strict=True))
            if "w1" in s and "w2" not in self.values:
                s["w2"] = round(1.0 - s["w1"], 12)
            if "k_max" in s:
                if s["k_max"] != int(s["k_max"]):
                    raise MtsError(f"--grid k_max: {s['k_max']:g} is not a whole number")
                s["k_max"] = int(s["k_max"])
            out.append(s)
        return out or [{}]


def parse_sweep_grid(items: list[str]) -> SweepGrid:
    log_taus: list[float] = []
    values: dict[str, list[Any]] = {}
    for item in items:
        key, eq, text = item.partition("=")
        key = key.strip()
        if not eq:
            raise MtsError(f"--grid {item!r}: expected NAME=VALUES")
        if key == "tau":
            taus = parse_grid(text)
            if np.any(taus <= 0):
                raise MtsError(f"--grid {item!r}: tau must be > 0")
            log_taus += np.log(taus).tolist()
        elif key == "log_tau":
            log_taus += parse_grid(text).tolist()
        elif key in NUMERIC:
            values[key] = parse_grid(text).tolist()
        elif key in TEXT:
            sep = "," if key == "gradient" else ";"
            values[key] = [v.strip() for v in text.split(sep) if v.strip()]
        else:
            raise MtsError(
                f"--grid {item!r}: unknown parameter {key!r}; known: tau, log_tau, "
                f"{', '.join(NUMERIC + TEXT)}"
            )
    return SweepGrid(tuple(sorted(set(log_taus))), values)


def _sweep_one(args: tuple[TrialInput, RigProfile, SweepGrid, ReplayConfig]) -> Any:
    inp, rig, grid, base = args
    rows = []
    settings = grid.settings()
    try:
        for seg_spec in grid.values.get("segmenter", [base.segmenter]):
            seg = None if seg_spec == LOGGED else get_segmenter(seg_spec)
            if grid.log_taus and not isinstance(seg, RotatedHsvGaussian):
                raise MtsError(f"a tau grid needs rotated-hsv-gaussian, not {seg_spec!r}")
            data = extract(inp, rig, seg_spec, grid.log_taus)  # read and segment once
            for geom in grid.values.get("geometry", [base.geometry]):
                for t_index in range(max(len(grid.log_taus), 1)):
                    for s in settings:
                        config = ReplayConfig(
                            **{**base.__dict__, "segmenter": seg_spec, "geometry": geom, **s}
                        )
                        ev = evaluate(data, config, t_index)
                        log_tau = grid.log_taus[t_index] if grid.log_taus else math.nan
                        rows.append(
                            {
                                "segmenter": seg_spec,
                                "geometry": geom or "recorded",
                                "log_tau": log_tau,
                                **ev.metrics,  # holds the recorded condition ...
                                **s,  # ... which the swept values override
                            }
                        )
    except MtsError as err:
        return failure(inp.path, "sweep", err)
    return rows


def run_sweep(
    inputs: list[TrialInput],
    rig: RigProfile,
    grid: SweepGrid,
    base: ReplayConfig,
    jobs: int = 1,
    dask: str | None = None,
) -> tuple[pd.DataFrame, list[dict[str, str]]]:
    """One tidy row per (trial, setting), in input order; and the failed trials. Every
    setting is checked before any trial is read."""
    for s in grid.settings():
        ReplayConfig(**{**base.__dict__, **s})
    rows: list[dict[str, Any]] = []
    failed: list[dict[str, str]] = []
    tasks = [(i, rig, grid, base) for i in inputs]
    for res in parallel_map(_sweep_one, tasks, jobs, dask):
        if isinstance(res, dict):
            failed.append(res)
        else:
            rows += res
    return pd.DataFrame(rows), failed


def summarise(rows: pd.DataFrame, grid: SweepGrid) -> pd.DataFrame:
    """Metrics by setting and method: mean delta-A, mean f_N, trials, censored."""
    keys = [
        "segmenter",
        "geometry",
        "log_tau",
        *[k for k in (*NUMERIC, "gradient") if k in rows.columns and k in {*grid.values, "w2"}],
    ]
    keys = list(dict.fromkeys(k for k in keys if k in rows.columns))
    used = rows.assign(_used=~rows["censored"].astype(bool))
    out = []
    for setting, grp in used.groupby(keys, dropna=False, sort=True):
        row = dict(zip(keys, setting if isinstance(setting, tuple) else (setting,), strict=True))
        for method, g in grp.groupby("method"):
            u = g[g["_used"]]
            row[f"{method}_n"] = len(u)
            row[f"{method}_censored"] = int((~g["_used"]).sum())
            row[f"{method}_delta_area_pct"] = u["delta_area_pct"].mean() if len(u) else math.nan
            row[f"{method}_f_N"] = u["f_N"].mean() if len(u) else math.nan
            if "angle_to_true_deg" in g.columns:  # over all trials: censoring moves no angle
                row[f"{method}_angle_to_true_deg"] = g["angle_to_true_deg"].median()
        out.append(row)
    return pd.DataFrame(out)


LOWER_IS_BETTER = ("angle_to_true_deg",)


def best_setting(summary: pd.DataFrame, by: str) -> pd.Series | None:
    """The setting with the best 3DMTS ``by``: the highest mean delta_area_pct or f_N,
    or the lowest median (over trials of each trial's median) angle_to_true_deg."""
    col = f"3dmts_{by}"
    if col not in summary or summary[col].isna().all():
        return None
    best = summary[col].idxmin() if by in LOWER_IS_BETTER else summary[col].idxmax()
    return summary.loc[best]
