"""Paired statistics of the two methods on the same scenes (pure numpy and pandas).

Trials of 3DMTS and the naive baseline run on the same scene form a pair; a pair is
dropped together when either side is censored. Intervals are percentile bootstrap
intervals of the mean paired difference, seeded so that a table regenerates exactly.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

N_BOOT = 4000
LEVEL = 0.95
METHOD_SUFFIXES = ("-3dmts", "-naive")


def bootstrap_mean_ci(
    x: ArrayLike, level: float = LEVEL, n_boot: int = N_BOOT, seed: int = 0
) -> tuple[float, float, float]:
    """Mean of ``x`` and its percentile bootstrap interval at ``level``; NaNs for no
    data, and a zero-width interval for one value.

    >>> bootstrap_mean_ci([1.0, 1.0, 1.0])
    (1.0, 1.0, 1.0)
    """
    return bootstrap_ci(x, "mean", level, n_boot, seed)


def bootstrap_ci(
    x: ArrayLike, statistic: str = "mean", level: float = LEVEL, n_boot: int = N_BOOT, seed: int = 0
) -> tuple[float, float, float]:
    """``statistic`` ("mean" or "median") of ``x`` and its percentile bootstrap interval.
    One value has no interval (NaN bounds): resampling it would give a width of zero."""
    a = np.asarray(x, dtype=np.float64)
    if a.size == 0:
        return math.nan, math.nan, math.nan
    fns: dict[str, Callable[..., Any]] = {"mean": np.mean, "median": np.median}
    fn = fns[statistic]
    if a.size == 1:
        return float(fn(a)), math.nan, math.nan
    rng = np.random.default_rng(seed)
    stats = fn(a[rng.integers(0, a.size, (n_boot, a.size))], axis=1)
    lo, hi = np.percentile(stats, [50 * (1 - level), 50 * (1 + level)])
    return float(fn(a)), float(lo), float(hi)


METHOD_MEANS = ("delta_area_pct", "f_N", "steps")


def method_means(
    trials: pd.DataFrame, methods: tuple[str, ...] = ()
) -> dict[str, dict[str, float]]:
    """Per method (those of ``trials``, or ``methods``, each present or not): ``n`` trials
    scored (not censored), ``censored``, and the mean of each of METHOD_MEANS over the
    scored trials (NaN when none). A table without a ``censored`` column censors none."""
    censored = (
        trials["censored"].astype(bool)
        if "censored" in trials
        else pd.Series(False, index=trials.index)
    )
    out = {}
    for method in methods or tuple(sorted(trials["method"].unique())):
        mine = trials["method"] == method
        used = trials[mine & ~censored]
        row: dict[str, float] = {"n": len(used), "censored": int((mine & censored).sum())}
        row |= {k: used[k].mean() if len(used) else math.nan for k in METHOD_MEANS if k in trials}
        out[method] = row
    return out


def pair_keys(trials: pd.DataFrame) -> pd.Series:
    """The scene each trial ran on: the ``scene`` condition where recorded, else the trial
    id without its ``-3dmts`` / ``-naive`` suffix (the simulator's naming)."""
    ids = trials["trial"].astype(str)
    stripped = ids.str.replace(r"-(3dmts|naive|single-view)$", "", regex=True)
    if "scene" in trials.columns:  # scenes are numbered per dataset: "<dataset>/" kept
        dataset = ids.str.extract(r"^(.*/)", expand=False).fillna("")
        scene = dataset + trials["scene"].astype(str)
        return scene.where(trials["scene"].notna(), stripped).astype(str)
    return stripped


def paired_differences(
    trials: pd.DataFrame, metric: str, a: str = "3dmts", b: str = "naive"
) -> tuple[pd.Series, int]:
    """Per scene with both methods: ``metric`` of method ``a`` minus that of ``b`` (3DMTS
    minus naive by default), and the number of such pairs dropped because either side is
    censored."""
    t = trials.assign(_pair=pair_keys(trials), _cens=trials["censored"].astype(bool))
    wide = t.pivot_table(index="_pair", columns="method", values=[metric, "_cens"], aggfunc="first")
    if ("_cens", a) not in wide.columns or ("_cens", b) not in wide.columns:
        return pd.Series(dtype=float), 0
    both = wide.dropna(subset=[(metric, a), (metric, b)])
    cens = both[("_cens", a)].astype(bool) | both[("_cens", b)].astype(bool)
    kept = both[~cens]
    return kept[(metric, a)] - kept[(metric, b)], int(cens.sum())


def unpaired(trials: pd.DataFrame, a: str = "3dmts", b: str = "naive") -> int:
    """Scenes run by one of methods ``a`` and ``b`` only (the other's trial failed to
    read, or is missing): they count in that method's mean, but in no paired difference."""
    t = trials[trials["method"].isin((a, b))]
    methods = t.groupby(pair_keys(t))["method"].nunique()
    return int((methods == 1).sum())
