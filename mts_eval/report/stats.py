"""Paired statistics of the two methods on the same scenes (numpy, pandas, scipy's t).

Trials of 3DMTS and the naive baseline run on the same scene form a pair; a pair is
dropped together when either side scores no trial (censored), and a method's repeated
trials of one scene are averaged first. The mean paired difference has its Student-t
interval; a median has the distribution-free interval of its order statistics.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike
from scipy.special import stdtrit

LEVEL = 0.95
METHOD_SUFFIXES = ("-3dmts", "-naive")


def mean_ci(x: ArrayLike, level: float = LEVEL) -> tuple[float, float, float]:
    """Mean of ``x`` and its Student-t interval at ``level``,
    ``mean +- t_{n-1} s / sqrt(n)`` (s the sample standard deviation): exact for normal
    data. NaNs for no data; one value has no interval (NaN bounds).

    A percentile bootstrap, used before, covers far less than it says with few pairs
    (tests/test_stats.py: 75 % at n = 3, 85 % at n = 5 for a nominal 95 %).

    >>> mean_ci([1.0, 1.0, 1.0])
    (1.0, 1.0, 1.0)
    """
    a = np.asarray(x, dtype=np.float64)
    if a.size == 0:
        return math.nan, math.nan, math.nan
    mean = float(a.mean())
    if a.size == 1:
        return mean, math.nan, math.nan
    half = float(stdtrit(a.size - 1, 0.5 + level / 2)) * float(a.std(ddof=1)) / math.sqrt(a.size)
    return mean, mean - half, mean + half


def median_ci(x: ArrayLike, level: float = LEVEL) -> tuple[float, float, float]:
    """Median of ``x`` and its distribution-free interval: the order statistics
    ``[x_(k), x_(n+1-k)]`` with the largest k for which ``P(B < k) <= (1 - level) / 2``,
    B ~ Binomial(n, 1/2), so that it covers the true median with probability at least
    ``level`` for any continuous distribution. NaN bounds where n is too small for one
    (n < 6 at 95 %); NaNs for no data.

    >>> median_ci([5.0, 1.0, 4.0, 2.0, 3.0, 6.0])
    (3.5, 1.0, 6.0)
    """
    a = np.sort(np.asarray(x, dtype=np.float64))
    if a.size == 0:
        return math.nan, math.nan, math.nan
    n, k, below = a.size, 0, 0.0
    while True:  # below = P(B <= k), B ~ Binomial(n, 1/2)
        below += math.comb(n, k) / 2.0**n
        if below > (1 - level) / 2:
            break
        k += 1
    if k == 0:
        return float(np.median(a)), math.nan, math.nan
    return float(np.median(a)), float(a[k - 1]), float(a[n - k])


def interval(
    x: ArrayLike, statistic: str = "mean", level: float = LEVEL
) -> tuple[float, float, float]:
    """``statistic`` ("mean" or "median") of ``x`` and its interval at ``level``
    (``mean_ci``, ``median_ci``)."""
    fns: dict[str, Callable[[ArrayLike, float], tuple[float, float, float]]] = {
        "mean": mean_ci,
        "median": median_ci,
    }
    return fns[statistic](x, level)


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
