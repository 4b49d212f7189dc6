"""Paired statistics of the two methods on the same scenes (pure numpy and pandas).

Trials of 3DMTS and the naive baseline run on the same scene form a pair; a pair is
dropped together when either side scores no trial (censored), and a method's repeated
trials of one scene are averaged first. Intervals are percentile bootstrap
intervals of the mean paired difference, seeded so that a table regenerates exactly.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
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


@dataclass(frozen=True)
class Pairs:
    """The paired comparison of methods ``a`` and ``b`` on one metric: ``diffs`` per scene
    (a minus b), ``dropped`` scenes both ran where a side scores no trial (censored, or the
    metric not finite), ``unpaired`` scenes run by one of them only, and ``repeated``
    scenes where a method ran more than once (its scored trials are averaged, so each
    scene counts once)."""

    diffs: pd.Series
    dropped: int
    unpaired: int
    repeated: int

    def text(self) -> str:
        """The counts as a table cell shows them (``counts_text``)."""
        return counts_text(len(self.diffs), self.dropped, self.unpaired, self.repeated)


def counts_text(n: int, dropped: int, unpaired: int = 0, repeated: int = 0) -> str:
    """A pairs cell: "12 (1 dropped, 2 unpaired, 1 repeated, averaged)"; the last two
    only when there are any."""
    said = [(dropped, "dropped"), (unpaired, "unpaired"), (repeated, "repeated, averaged")]
    return f"{n} ({', '.join(f'{k} {what}' for k, what in said if k or what == 'dropped')})"


def pairs(trials: pd.DataFrame, metric: str, a: str = "3dmts", b: str = "naive") -> Pairs:
    """Per scene with both methods: the mean ``metric`` of method ``a``'s scored trials
    minus that of ``b``'s (3DMTS minus naive by default); a trial scores when it is not
    censored and its metric is finite."""
    t = trials[trials["method"].isin((a, b))]
    t = t.assign(_pair=pair_keys(t).to_numpy(), _value=t[metric].astype(float))
    scored = ~t["censored"].astype(bool) & np.isfinite(t["_value"])
    runs = t.groupby(["_pair", "method"]).size().unstack(fill_value=0)
    means = t[scored].groupby(["_pair", "method"])["_value"].mean().unstack()
    both = runs.index[(runs.get(a, 0) > 0) & (runs.get(b, 0) > 0)] if len(runs) else runs.index
    means = means.reindex(index=both, columns=[a, b])
    kept = means.dropna()
    return Pairs(
        kept[a] - kept[b],
        dropped=len(means) - len(kept),
        unpaired=len(runs) - len(both),
        repeated=int((runs.loc[both] > 1).any(axis=1).sum()),
    )
