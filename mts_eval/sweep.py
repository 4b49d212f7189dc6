"""Parameter sweeps over a dataset: every trial is read and segmented once per
(segmenter, geometry); every threshold comes from one level lookup per image; weights,
gradient forms and stopping rules are recombined from the same per-camera p and m.

Grid syntax (one ``--grid`` per parameter): ``tau=1e-9,1e-8`` or ``log_tau=-30:-10:16``
(rotated-hsv-gaussian thresholds), ``w1=0.8,1.0`` (w2 = 1 - w1 unless a w2 grid or a w2
is given, and the other way round), ``w2=...``, ``eps=...``, ``p_max=...``, ``k_max=...``,
``gradient=paper,relative``, ``geometry=harvey-2019;sphere:r=0.06``, ``segmenter=a;b``
(semicolons, since specs hold commas) and ``cameras=all,plus,corners`` (camera subsets of
each array; index lists with semicolons: ``cameras=1,3,4,5,7;plus``).
"""

from __future__ import annotations

import itertools
import math
import shlex
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from mts_eval.errors import MtsError
from mts_eval.importers import RigProfile, TrialInput
from mts_eval.parallel import Progress, Said, parallel_map
from mts_eval.registry import number_text, parse_grid
from mts_eval.replay import ReplayConfig, TrialData, evaluate, extract, failure
from mts_eval.replay.batch import DistinctIds, worker_died
from mts_eval.replay.config import derived_weight, with_weights
from mts_eval.report.stats import interval, method_means, pair_keys, pairs
from mts_eval.segment import require_sweep, threshold_once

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
            if "k_max" in s:
                if s["k_max"] != int(s["k_max"]):
                    raise MtsError(f"sweep grid k_max: {s['k_max']:g} is not a whole number")
                s["k_max"] = int(s["k_max"])
            out.append(s)
        return out or [{}]


def parse_sweep_grid(items: list[str]) -> SweepGrid:
    """The grid of NAME=VALUES items; a name given twice sweeps the values of both, and a
    value given twice is one setting."""
    log_taus: list[float] = []
    values: dict[str, list[Any]] = {}
    for item in items:
        key, eq, text = item.partition("=")
        key = key.strip()
        if not eq:
            raise MtsError(f"sweep grid {item!r}: expected NAME=VALUES")
        if key == "tau":
            taus = parse_grid(text)
            if np.any(taus <= 0):
                raise MtsError(f"sweep grid {item!r}: tau must be > 0")
            log_taus += np.log(taus).tolist()
        elif key == "log_tau":
            log_taus += parse_grid(text).tolist()
        elif key in NUMERIC:
            values[key] = [*values.get(key, []), *parse_grid(text).tolist()]
        elif key in TEXT or key == "cameras":
            values[key] = [*values.get(key, []), *_words(key, text)]
        else:
            raise MtsError(
                f"sweep grid {item!r}: unknown parameter {key!r}; known: tau, log_tau, "
                f"{', '.join(NUMERIC + TEXT)}, cameras"
            )
    values = {k: list(dict.fromkeys(v)) for k, v in values.items()}  # each value once
    if "cameras" in values:  # camera subsets are geometries: of each one swept, else recorded
        subsets = values.pop("cameras")
        arrays = values.get("geometry", [""])
        values["geometry"] = [
            f"{a}{',' if ':' in a else ':'}cameras={c}" if a else f"cameras={c}"
            for a in arrays
            for c in subsets
        ]
    return SweepGrid(tuple(sorted(set(log_taus))), values)


def _words(key: str, text: str) -> list[str]:
    """A text parameter's values: gradient forms split at commas, geometries at
    semicolons, camera subsets at semicolons where there are any (index lists hold commas:
    'cameras=1,3,4,5,7;plus'), else at commas."""
    sep = "," if key == "gradient" or (key == "cameras" and ";" not in text) else ";"
    return [v.strip() for v in text.split(sep) if v.strip()]


def setting_row(
    data: TrialData, config: ReplayConfig, t_index: int, log_tau: float, swept: dict[str, Any]
) -> dict[str, Any]:
    """One trial's metrics at one setting, the setting's values beside them."""
    return {
        "segmenter": config.segmenter,
        "geometry": config.geometry or "recorded",
        "log_tau": log_tau,
        **evaluate(data, config, t_index).metrics,  # holds the recorded condition ...
        **swept,  # ... which the swept values override
    }


def _sweep_one(args: tuple[TrialInput, RigProfile | None, SweepGrid, ReplayConfig, int]) -> Any:
    inp, rig, grid, base, threads = args
    rows = []
    settings = [with_weights(s, base) for s in grid.settings()]
    try:
        for seg_spec in grid.values.get("segmenter", [base.segmenter]):
            data = extract(inp, rig, seg_spec, grid.log_taus, threads=threads)  # read once
            for geom in grid.values.get("geometry", [base.geometry]):
                for t_index in range(max(len(grid.log_taus), 1)):
                    for s in settings:
                        config = ReplayConfig(
                            **{**base.__dict__, "segmenter": seg_spec, "geometry": geom, **s}
                        )
                        log_tau = grid.log_taus[t_index] if grid.log_taus else math.nan
                        rows.append(setting_row(data, config, t_index, log_tau, s))
    except MtsError as err:
        return failure(inp.path, "sweep", err)
    return rows


def run_sweep(
    inputs: list[TrialInput],
    rig: RigProfile | None,
    grid: SweepGrid,
    base: ReplayConfig,
    jobs: int = 1,
    dask: str | None = None,
    progress: Progress | None = None,
    said: Said | None = None,
    threads: int = 1,
) -> tuple[pd.DataFrame, list[dict[str, str]]]:
    """One tidy row per (trial, setting), in input order; and the failed trials. Every
    setting is checked before any trial is read. ``said``: ``parallel_map``'s;
    ``threads``: those segmenting each capture's images in a worker."""
    for s in grid.settings():
        ReplayConfig(**{**base.__dict__, **with_weights(s, base)})
    segmenters = grid.values.get("segmenter", [base.segmenter])
    threshold_once(segmenters, bool(grid.log_taus))
    if grid.log_taus:
        require_sweep(segmenters, "a tau grid")
    rows: list[dict[str, Any]] = []
    failed: list[dict[str, str]] = []
    tasks = [(i, rig, grid, base, threads) for i in inputs]
    ids = DistinctIds()
    results = parallel_map(_sweep_one, tasks, jobs, dask, progress, worker_died, said)
    for inp, res in zip(inputs, results, strict=True):
        if isinstance(res, dict):
            failed.append(res)
        else:
            for row in res[:1]:
                ids.add(str(row["trial"]), inp.path)
            rows += res
    return pd.DataFrame(rows), failed


def setting_keys(rows: pd.DataFrame, grid: SweepGrid) -> list[str]:
    """The columns that name a setting of the sweep: the swept parameters (with a swept
    weight the other, which it sets). An unswept weight is the trials' own condition, not
    a setting: a dataset recorded at several weights is not split into settings by them."""
    derived = derived_weight(grid.values)
    swept = [k for k in (*NUMERIC, "gradient") if k in grid.values or k == derived]
    keys = ["segmenter", "geometry", "log_tau", *swept]
    return list(dict.fromkeys(k for k in keys if k in rows.columns))


LOWER_IS_BETTER = ("angle_to_true_deg",)
# the statistic over trials that ranks each metric: censoring moves no angle, so the angle
# is taken over every trial; dA and f_N over the trials the rule stopped in the recording
STATISTIC = {"delta_area_pct": "mean", "f_N": "mean", "angle_to_true_deg": "median"}


def counts_for(rows: pd.DataFrame, by: str) -> pd.Series:
    """Per row: whether its trial counts for ``by`` (not censored; any trial for angles)."""
    if by == "angle_to_true_deg":
        return rows[by].notna()
    return ~rows["censored"].astype(bool)


def summarise(rows: pd.DataFrame, grid: SweepGrid, by: str = "delta_area_pct") -> pd.DataFrame:
    """One row per setting, ranked by the 3DMTS ``by`` (best first): per method n,
    censored, mean dA and f_N (median angle); the ranking statistic's 95 % interval
    (Student-t for a mean, order statistics for a median); the paired difference to the
    best setting on the trials both score, with its interval and the number of trials it
    pairs (``vs_best_n``), and ``tie_with_best`` unless that interval excludes 0 (the data
    cannot tell the two apart); and the paired 3DMTS - naive dA with its interval and
    dropped pairs. A setting that scores no trial ranks last; one that scores fewer than
    half of its 3DMTS trials, or fewer than 2 (``few_scored``: its statistic comes from
    the few trials the rule stopped within the recording), ranks after every setting that
    scores more."""
    keys = setting_keys(rows, grid)
    stat = STATISTIC[by]
    out = []
    for setting, grp in rows.groupby(keys, dropna=False, sort=True):
        row = dict(zip(keys, setting if isinstance(setting, tuple) else (setting,), strict=True))
        for method, means in method_means(grp).items():
            for key in ("n", "censored", "delta_area_pct", "f_N"):
                row[f"{method}_{key}"] = means[key]
            if "angle_to_true_deg" in grp.columns:
                angles = grp.loc[grp["method"] == method, "angle_to_true_deg"]
                row[f"{method}_angle_to_true_deg"] = angles.median()
        mine = grp[(grp["method"] == "3dmts") & counts_for(grp, by)] if by in grp else grp[:0]
        _, row[f"3dmts_{by}_lo"], row[f"3dmts_{by}_hi"] = interval(mine[by], stat)
        paired = pairs(grp, "delta_area_pct")
        row["paired_delta_area_pct"], row["paired_lo"], row["paired_hi"] = interval(paired.diffs)
        row["pairs"], row["pairs_dropped"] = len(paired.diffs), paired.dropped
        row["unpaired"], row["pairs_repeated"] = paired.unpaired, paired.repeated
        out.append(row)
    summary = pd.DataFrame(out)
    col = f"3dmts_{by}"
    if col not in summary or summary[col].isna().all():
        return summary
    summary["few_scored"] = summary["3dmts_n"] < np.maximum(
        2, np.ceil((summary["3dmts_n"] + summary["3dmts_censored"]) / 2)
    )
    summary = summary.sort_values(
        ["few_scored", col], ascending=[True, by in LOWER_IS_BETTER], kind="stable"
    )
    summary.insert(len(keys), "rank", range(1, len(summary) + 1))
    return _versus_best(rows, summary.reset_index(drop=True), keys, by)


def _setting_id(table: pd.DataFrame, keys: list[str]) -> pd.Series:
    ids = ["|".join(map(str, r)) for r in table[keys].itertuples(index=False, name=None)]
    return pd.Series(ids, index=table.index)


def _versus_best(
    rows: pd.DataFrame, summary: pd.DataFrame, keys: list[str], by: str
) -> pd.DataFrame:
    """vs_best (and its interval) and tie_with_best for every setting: paired on the
    3DMTS trials that both it and the best setting score; a tie unless the interval
    excludes 0."""
    mine = rows[(rows["method"] == "3dmts") & counts_for(rows, by)]
    wide = mine.assign(_sid=_setting_id(mine, keys)).pivot(index="trial", columns="_sid", values=by)
    sids = _setting_id(summary, keys)
    best = wide[sids[0]]
    vs, lo, hi, n, tie = [], [], [], [], []
    for sid in sids:
        d = (wide[sid] - best).dropna() if sid in wide else pd.Series(dtype=float)
        m, a, b = interval(d, STATISTIC[by])
        vs.append(m)
        lo.append(a)
        hi.append(b)
        n.append(len(d))
        # different only where an interval excludes 0 (none, from too few trials: a tie)
        tie.append(bool(len(d)) and not (a > 0 or b < 0) and sid != sids[0])
    return summary.assign(vs_best=vs, vs_best_lo=lo, vs_best_hi=hi, vs_best_n=n, tie_with_best=tie)


def inert_parameters(rows: pd.DataFrame, grid: SweepGrid, by: str) -> list[str]:
    """The swept parameters (more than one value) whose values change no trial's 3DMTS
    ``by`` nor its censoring, at any setting of the others."""
    keys = setting_keys(rows, grid)
    mine = rows[rows["method"] == "3dmts"]
    out = []
    derived = derived_weight(grid.values)
    for k in keys:
        if mine[k].nunique(dropna=False) < 2 or k == derived:
            continue  # a weight derived from the other is judged with it
        others = [o for o in keys if o not in (k, derived)] + ["trial"]
        g = mine.groupby(others, dropna=False)
        if (g[by].nunique(dropna=False) <= 1).all() and (g["censored"].nunique() <= 1).all():
            out.append(k)
    return out


def compact(summary: pd.DataFrame, keys: list[str], by: str) -> pd.DataFrame:
    """The columns of ``summary`` to print: setting, rank, n, the ranking statistic with
    its interval, the paired difference to the best and the tie flag."""
    col = f"3dmts_{by}"
    cols = [*keys, "rank", "3dmts_n", "3dmts_censored", col, f"{col}_lo", f"{col}_hi"]
    cols += ["vs_best", "vs_best_n", "tie_with_best", "few_scored"]
    return summary[[c for c in cols if c in summary]]


def best_setting(summary: pd.DataFrame, by: str) -> pd.Series | None:
    """The first-ranked setting (see ``summarise``), or None when no setting scored."""
    if "rank" not in summary:
        return None
    return summary.iloc[0]


@dataclass(frozen=True)
class Ranking:
    """A sweep's (or a tune's) settings ranked by one metric: ``summary`` per setting
    (of the scenes not held out), the ``best`` row (None when no setting scores), the
    parameters that change nothing (``inert``, read off a full grid only), the setting
    ``keys``, those with one value in every setting (``fixed``), those swept (``swept``;
    a weight set as 1 less the swept one is shown beside it, not as swept) and the table
    as printed (``shown``: compact, without the fixed keys)."""

    summary: pd.DataFrame
    best: pd.Series | None
    inert: list[str]
    keys: list[str]
    fixed: list[str]
    swept: list[str]
    shown: pd.DataFrame


def rank(rows: pd.DataFrame, grid: SweepGrid, by: str, full_grid: bool = True) -> Ranking:
    """The settings of ``rows`` (``run_sweep``'s, or a tune's with ``full_grid`` False:
    samples of a space, where no parameter can be read as inert) ranked by ``by``."""
    held = rows.get("held_out")
    summary = summarise(rows if held is None else rows[~held], grid, by)
    keys = setting_keys(rows, grid)
    fixed = [k for k in keys if len(summary) > 1 and summary[k].nunique(dropna=False) == 1]
    derived = derived_weight(grid.values)
    return Ranking(
        summary,
        best_setting(summary, by),
        inert_parameters(rows, grid, by) if full_grid else [],
        keys,
        fixed,
        [k for k in keys if summary[k].nunique(dropna=False) > 1 and k != derived],
        compact(summary, keys, by).drop(columns=fixed),
    )


def inert_text(inert: list[str], by: str) -> str:
    """One line naming the swept parameters that change nothing."""
    weights = {"w1", "w2"} & set(inert)
    why = (
        ": replayed offline, weights re-score the recorded path (f) and the stopping rule "
        "but cannot move the arm"
        if weights
        else ""
    )
    return (
        f"{', '.join(inert)} change{'s' if len(inert) == 1 else ''} nothing over this grid "
        f"(every trial's 3DMTS {by} and censoring are the same at each value){why}"
    )


def best_text(best: pd.Series, by: str, keys: list[str], summary: pd.DataFrame) -> str:
    """The best setting, its statistic with interval, and how many settings tie with it."""
    stat, col = STATISTIC[by], f"3dmts_{by}"
    setting = ", ".join(f"{k}={best[k]}" for k in keys if not pd.isna(best[k]))
    ties = int(summary["tie_with_best"].sum())
    tied = (
        f"; {ties} other setting(s) tie with it (the paired difference's 95 % interval does "
        "not exclude 0)"
        if ties
        else "; no other setting ties with it"
    )
    lo, hi = best[col + "_lo"], best[col + "_hi"]
    n = int(best["3dmts_n"])
    interval = f"({n} trial(s): no interval)" if pd.isna(lo) else f"[{lo:.4g}, {hi:.4g}]"
    censored = int(best["3dmts_censored"])
    few = (
        f"; it scores only {n} of {n + censored} 3DMTS trials"
        + (" (the others censored)" if censored else "")
        + ", as does every setting"
        if best.get("few_scored")
        else ""
    )
    return f"best by {stat} 3DMTS {by}: {setting}: {best[col]:.4g} {interval}, n={n}" + tied + few


def held_out(rows: pd.DataFrame, fraction: float, seed: int = 0) -> pd.Series:
    """Per row: whether its scene is held out, one of ``round(fraction * scenes)`` scenes
    drawn with ``seed`` (both methods' trials of a scene on the same side, so pairs stay
    whole). The best setting is chosen on the others and measured on these: chosen and
    measured on the same trials, its statistic is the best of many noisy ones, biased up."""
    if not 0 < fraction < 1:
        raise MtsError(f"the held-out share must lie between 0 and 1, got {fraction:g}")
    scene = pair_keys(rows)
    scenes = sorted(scene.unique())
    k = round(fraction * len(scenes))
    if not 0 < k < len(scenes):
        raise MtsError(
            f"{len(scenes)} scene(s) cannot be split with {fraction:g} held out: each side "
            "needs one"
        )
    chosen = np.random.default_rng(seed).choice(len(scenes), k, replace=False)
    return scene.isin({scenes[i] for i in chosen})


def held_out_result(
    rows: pd.DataFrame, held: pd.Series, best: pd.Series, grid: SweepGrid, by: str
) -> tuple[pd.Series | None, str]:
    """The best setting's summary row (``summarise``) on the held-out scenes' trials (None
    when it scores none of them), and one line that says it."""
    keys = setting_keys(rows, grid)
    mine = rows[held]
    n_scenes = int(pair_keys(mine).nunique())
    summary = summarise(mine[_setting_id(mine, keys) == "|".join(map(str, best[keys]))], grid, by)
    if summary.empty or "rank" not in summary:
        return None, f"held out ({n_scenes} scene(s)): the best setting scores none of their trials"
    row = summary.iloc[0]
    col = f"3dmts_{by}"
    lo, hi = row[col + "_lo"], row[col + "_hi"]
    ci = "no interval" if pd.isna(lo) else f"[{lo:.4g}, {hi:.4g}]"
    paired = (
        f"; paired 3DMTS - naive dA {row['paired_delta_area_pct']:+.4g} "
        f"[{row['paired_lo']:+.4g}, {row['paired_hi']:+.4g}], {int(row['pairs'])} pair(s)"
        if not pd.isna(row.get("paired_lo"))
        else ""
    )
    return row, (
        f"on the {n_scenes} held-out scene(s), not used to choose it: {STATISTIC[by]} 3DMTS "
        f"{by} {row[col]:.4g} {ci}, n={int(row['3dmts_n'])}" + paired
    )


# the replay settings a replay command states when the sweep's base gave them (swept ones
# are stated from the best setting)
BASE_SETTINGS = (*NUMERIC, "gradient", "queue_init")


def replay_command(
    best: pd.Series,
    keys: list[str],
    inputs: list[str],
    base: ReplayConfig | None = None,
    extra: tuple[str, ...] = (),
) -> str:
    """The ``mts-eval replay`` command line that reproduces ``best``: the swept settings
    from ``best``, every other setting the sweep's ``base`` gave (an eps, a queue start,
    the moving average it ran with), and the ``extra`` arguments (a rig, say); every
    number as the shortest text that reads back to the same float (rounded, a threshold
    between the two values would give another result)."""
    seg = str(best["segmenter"])
    if "log_tau" in keys and not pd.isna(best["log_tau"]):
        seg += ("," if ":" in seg else ":") + f"log_tau={number_text(best['log_tau'])}"
    args = ["mts-eval", "replay", *inputs, "--segmenter", seg]
    geometry = best.get("geometry")
    if geometry in (None, "recorded") and base is not None:
        geometry = base.geometry
    if geometry not in (None, "recorded"):
        args += ["--geometry", str(geometry)]
    for k in BASE_SETTINGS:
        value = best[k] if k in keys else getattr(base, k, None)
        if value is not None:
            flag = "--" + k.replace("_", "-")
            args += [flag, number_text(value) if isinstance(value, float) else str(value)]
    if base is not None and base.moving_average:
        args.append("--moving-average")
    return " ".join(shlex.quote(a) for a in [*args, *extra]) + " --out REPLAY_DIR"
