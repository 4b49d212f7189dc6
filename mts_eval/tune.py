"""Search the replay settings with Optuna's TPE sampler where a full ``sweep`` grid is too
large.

Every trial is read and segmented once, for a ladder of thresholds over the log tau range
(one level lookup per image, as in ``sweep``); each Optuna trial is then arithmetic on those
p values. The objective is the sweep's ranking statistic (``sweep.STATISTIC``: the mean
3DMTS dA or f_N over the trials the rule stopped, or the median angle to the true gradient),
and the settings tried are ranked by ``sweep.summarise``, with the same intervals, paired
differences to the best and tie flags as a sweep of the same data.

Space syntax (one ``--space`` per parameter): ``log_tau=-30:-10`` or ``tau=1e-13:1e-4`` (a
range), ``w1=0.5:1``, ``eps=0.5:3``, ``p_max=0.2:0.6``, ``k_max=50:200`` (ranges, k_max whole
numbers), or a list of choices: ``w1=1,0.8``, ``gradient=paper,relative``,
``geometry=harvey-2019;sphere:r=0.06``, ``cameras=all,plus``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mts_eval.errors import MtsError
from mts_eval.fileio import code_digest, digest, spec_files
from mts_eval.importers import RigProfile, TrialInput, input_rig
from mts_eval.layout.rig import rig_toml
from mts_eval.parallel import Progress, Said, parallel_map
from mts_eval.replay import ReplayConfig, TrialData, config_dict, extract, failure
from mts_eval.replay.batch import DistinctIds, worker_died
from mts_eval.replay.config import with_weights
from mts_eval.segment import require_sweep, threshold_once
from mts_eval.sweep import (
    LOWER_IS_BETTER,
    NUMERIC,
    STATISTIC,
    SweepGrid,
    counts_for,
    held_out,
    parse_sweep_grid,
    setting_row,
)


@dataclass(frozen=True)
class Dimension:
    """One searched parameter: a range [low, high] or a list of choices."""

    name: str
    low: float = math.nan
    high: float = math.nan
    choices: tuple[Any, ...] = ()


@dataclass(frozen=True)
class Space:
    """The searched parameters, and the ladder of log thresholds segmented once."""

    dims: tuple[Dimension, ...]
    log_taus: tuple[float, ...]

    def names(self) -> list[str]:
        return [d.name for d in self.dims]


def _range(name: str, text: str) -> tuple[float, float]:
    lo, hi = (float(v) for v in text.split(":"))
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError
    if name == "tau":
        if lo <= 0:
            raise MtsError(f"search space tau={text}: tau must be > 0")
        return math.log(lo), math.log(hi)
    return lo, hi


def parse_space(items: list[str], tau_levels: int = 201) -> Space:
    """The ``--space`` items (see the module's docstring). A log tau range is segmented on
    ``tau_levels`` evenly spaced thresholds (at most 255)."""
    dims: list[Dimension] = []
    log_taus: tuple[float, ...] = ()
    choices: list[str] = []
    given = [item.partition("=")[0].strip().replace("log_tau", "tau") for item in items]
    if len(set(given)) < len(given):  # one dimension each: a second would be merged or lost
        raise MtsError(f"search space: a parameter is given twice in {items}")
    for item in items:
        name, eq, text = (part.strip() for part in item.partition("="))
        ranged = text.count(":") == 1 and name in ("tau", "log_tau", *NUMERIC)
        if not eq or not ranged:
            choices.append(item)  # a list of choices, parsed (and checked) as a sweep grid
            continue
        try:
            lo, hi = _range(name, text)
        except ValueError:
            expected = f"expected {name}=LOW:HIGH with LOW < HIGH"
            raise MtsError(f"search space {item!r}: {expected}") from None
        if name in ("tau", "log_tau"):
            if not 2 <= tau_levels <= 255:
                raise MtsError(f"tau levels {tau_levels}: must be from 2 to 255")
            log_taus = tuple(np.round(np.linspace(lo, hi, tau_levels), 10).tolist())
            dims.append(Dimension("log_tau", lo, hi))
        else:
            dims.append(Dimension(name, lo, hi))
    grid = parse_sweep_grid(choices)
    if grid.log_taus:
        log_taus = grid.log_taus
        dims.append(Dimension("log_tau", choices=grid.log_taus))
    dims += [Dimension(k, choices=tuple(v)) for k, v in grid.values.items()]
    if not dims:
        raise MtsError("search space: give at least one parameter to search")
    return Space(tuple(dims), log_taus)


def _suggest(trial: Any, space: Space) -> tuple[dict[str, Any], int]:
    """The setting Optuna proposes (see ``_setting``)."""
    for d in space.dims:
        if d.name == "log_tau" and not d.choices:  # a range: a rung of the ladder
            k = trial.suggest_int("log_tau_index", 0, len(space.log_taus) - 1)
            trial.set_user_attr("log_tau", space.log_taus[k])
        elif d.choices:
            trial.suggest_categorical(d.name, list(d.choices))
        elif d.name == "k_max":
            trial.suggest_int(d.name, math.ceil(d.low), math.floor(d.high))
        else:
            trial.suggest_float(d.name, d.low, d.high)
    return _setting(trial.params, space)


def _extract_one(
    args: tuple[TrialInput, RigProfile | None, str, tuple[float, ...], bool, int],
) -> Any:
    inp, rig, segmenter, log_taus, strict, threads = args
    try:
        return extract(inp, rig, segmenter, log_taus, strict, threads=threads)
    except MtsError as err:
        return failure(inp.path, "read", err)


@dataclass
class Tuning:
    """The extracted trials and the setting every Optuna trial is scored at."""

    data: list[TrialData]
    space: Space
    base: ReplayConfig
    by: str

    def rows(self, swept: dict[str, Any], t_index: int) -> list[dict[str, Any]]:
        """One row per trial at this setting, as ``sweep`` writes them."""
        swept = with_weights(swept, self.base)
        config = ReplayConfig(**{**self.base.__dict__, **swept})
        log_tau = self.space.log_taus[t_index] if self.space.log_taus else math.nan
        return [setting_row(d, config, t_index, log_tau, swept) for d in self.data]

    def score(self, rows: list[dict[str, Any]]) -> tuple[float, int, int]:
        """The sweep's statistic of the 3DMTS ``by`` over the trials it scores; n; censored."""
        table = pd.DataFrame(rows)
        mine = table[table["method"] == "3dmts"]
        used = mine[counts_for(mine, self.by)]
        value = float(getattr(used[self.by], STATISTIC[self.by])()) if len(used) else math.nan
        return value, len(used), int(mine["censored"].astype(bool).sum())


def prepare(
    inputs: list[TrialInput],
    rig: RigProfile | None,
    space: Space,
    base: ReplayConfig,
    by: str,
    strict: bool = False,
    jobs: int = 1,
    dask: str | None = None,
    progress: Progress | None = None,
    said: Said | None = None,
    threads: int = 1,
) -> tuple[Tuning, list[dict[str, str]]]:
    """Read and segment every trial once (for the whole threshold ladder), and check each
    at every geometry and gradient form of the space; the trials that fail are listed.
    ``said``: ``parallel_map``'s; ``threads``: those segmenting each capture's images in
    a worker."""
    if space.log_taus:
        require_sweep([base.segmenter], "a tau space")
    threshold_once([base.segmenter], bool(space.log_taus))
    tasks = [(i, rig, base.segmenter, space.log_taus, strict, threads) for i in inputs]
    data, failed, ids = [], [], DistinctIds()
    results = parallel_map(_extract_one, tasks, jobs, dask, progress, worker_died, said)
    for inp, res in zip(inputs, results, strict=True):
        if isinstance(res, dict):
            failed.append(res)
            continue
        ids.add(res.trial_id, inp.path)
        try:
            for d in space.dims:
                for choice in d.choices if d.name in ("geometry", "gradient") else ():
                    Tuning([res], space, base, by).rows({d.name: choice}, 0)
        except MtsError as err:
            failed.append(failure(inp.path, "evaluate", err))
            continue
        data.append(res)
    return Tuning(data, space, base, by), failed


def split(tuning: Tuning, fraction: float, seed: int = 0) -> tuple[Tuning, Tuning]:
    """The trials the study is run on, and those of the held-out scenes (``held_out``),
    which it never sees: the best setting is measured on them afterwards."""
    ids = pd.DataFrame(
        {
            "trial": [d.trial_id for d in tuning.data],
            "scene": [d.condition.get("scene") for d in tuning.data],
        }
    )
    held = held_out(ids, fraction, seed).tolist()
    kept = [d for d, h in zip(tuning.data, held, strict=True) if not h]
    out = [d for d, h in zip(tuning.data, held, strict=True) if h]
    return replace(tuning, data=kept), replace(tuning, data=out)


def held_out_rows(study: Any, held: Tuning) -> pd.DataFrame:
    """The held-out trials' rows at every setting the study finished (``held_out`` True)."""
    return _all_rows(study, held, {}).assign(held_out=True)


def setup_doc(
    inputs: list[TrialInput],
    items: list[str],
    tau_levels: int,
    t: Tuning,
    holdout: tuple[float, int] | None = None,
    rig: RigProfile | None = None,
) -> str:
    """What a study was run on (each input by path, manifest values and SHA-256, the rig
    profiles they were read with, the files the settings and profiles name, the held-out
    share and seed, and the code scoring it): a study is continued only with the same, so
    never over recordings, a profile or a model changed in place, another split of them,
    or with other code."""
    read: list[dict[str, Any]] = [
        {"path": str(Path(i.path).resolve()), "manifest": i.overrides}
        | {"sha256": digest(i.path)[1] if Path(i.path).exists() else None}
        for i in inputs
    ]
    rigs = [rig] if rig is not None else [input_rig(i, None) for i in _one_per_rig(inputs)]
    named = [t.base.segmenter, t.base.geometry]
    named += [s for r in rigs for s in (str(r.urdf_path() or ""), r.geometry)]
    doc = {
        "inputs": sorted(read, key=lambda r: str(r["path"])),
        "space": list(items),
        "tau_levels": tau_levels,
        "metric": t.by,
        "config": config_dict(t.base),
        "rigs": sorted(rig_toml(r) for r in rigs),
        "files": spec_files(named),
        "code": code_digest(),
    }
    if holdout is not None:
        doc["holdout"] = list(holdout)
    return json.dumps(doc, sort_keys=True, default=str)


def _one_per_rig(inputs: list[TrialInput]) -> list[TrialInput]:
    """An input of each rig the inputs' manifests name (or none)."""
    return list({i.rig: i for i in inputs}.values())


def require_optuna() -> Any:
    try:
        import optuna
    except ImportError:
        raise MtsError("tune needs Optuna: pip install 'mts-eval[tune]'") from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


def _other_setup(before: str | None, setup: str) -> str:
    """Why a study's ``setup`` (``setup_doc``) is not this one, in one phrase."""
    try:
        code = json.loads(before or "{}").get("code")
    except (ValueError, AttributeError):
        code = None
    if code != json.loads(setup)["code"]:
        scored = f"other mts-eval code ({code[:12]}...)" if code else "code it does not name"
        return (
            f"its trials were scored by {scored}: continuing would mix the two codes' "
            "values; use another study file or delete that one"
        )
    return (
        "holds a study of other inputs or settings (see its 'setup'); use another study "
        "file or delete that one"
    )


def optimise(
    tuning: Tuning,
    study_path: Path,
    setup: str,
    n_trials: int,
    seed: int,
    progress: Progress | None = None,
) -> tuple[Any, pd.DataFrame]:
    """Run the study in ``study_path`` (SQLite) until it holds ``n_trials`` trials (finished,
    or pruned where no 3DMTS trial scored);
    a study already there is continued when it was run on the same ``setup``, else refused.
    Returns the study and one row per (recorded trial, setting tried)."""
    optuna = require_optuna()
    study_path.parent.mkdir(parents=True, exist_ok=True)
    direction = "minimize" if tuning.by in LOWER_IS_BETTER else "maximize"
    storage = f"sqlite:///{study_path.resolve()}"
    names = optuna.study.get_all_study_names(storage)
    study = optuna.load_study(study_name="mts-eval", storage=storage) if names else None
    if study is not None and study.user_attrs.get("setup") != setup:
        raise MtsError(f"{study_path}: {_other_setup(study.user_attrs.get('setup'), setup)}")
    done = 0 if study is None else len(_counted(study))
    sampler = optuna.samplers.TPESampler(seed=seed + done)  # a resumed study samples anew
    study = optuna.create_study(
        study_name="mts-eval",
        storage=storage,
        direction=direction,
        sampler=sampler,
        load_if_exists=True,
    )
    study.set_user_attr("setup", setup)
    cache: dict[str, list[dict[str, Any]]] = {}

    def objective(trial: Any) -> float:
        swept, t_index = _suggest(trial, tuning.space)
        try:
            rows = tuning.rows(swept, t_index)
        except MtsError as err:  # e.g. w1 = w2 = 0: no objective
            trial.set_user_attr("error", str(err))
            raise optuna.TrialPruned(str(err)) from None
        value, n, censored = tuning.score(rows)
        trial.set_user_attr("n", n)
        trial.set_user_attr("censored", censored)
        cache[_key(trial.params)] = rows
        if math.isnan(value):
            trial.set_user_attr("error", "no 3DMTS trial scored at this setting")
            raise optuna.TrialPruned("no 3DMTS trial scored")
        return value

    left = max(n_trials - done, 0)
    ran = iter(range(1, left + 1))
    callbacks = [] if progress is None else [lambda *_: progress(next(ran), left)]
    if left:
        study.optimize(objective, n_trials=left, callbacks=callbacks)
    return study, _all_rows(study, tuning, cache)


def _counted(study: Any) -> list[Any]:
    """The trials that count towards --n-trials: finished or pruned (not running)."""
    from optuna.trial import TrialState

    return [t for t in study.trials if t.state in (TrialState.COMPLETE, TrialState.PRUNED)]


def _finished(study: Any) -> list[Any]:
    from optuna.trial import TrialState

    return [t for t in study.trials if t.state == TrialState.COMPLETE]


def _key(params: dict[str, Any]) -> str:
    return json.dumps(params, sort_keys=True, default=str)


def _all_rows(study: Any, tuning: Tuning, cache: dict[str, list[dict[str, Any]]]) -> pd.DataFrame:
    """The rows of every distinct setting the study finished (those of a resumed study's
    earlier runs recomputed), each with the number of the first Optuna trial that tried it."""
    out: dict[str, list[dict[str, Any]]] = {}
    for t in _finished(study):
        key = _key(t.params)
        if key in out:
            continue
        rows = cache.get(key)
        if rows is None:
            rows = tuning.rows(*_setting(t.params, tuning.space))
        out[key] = [{**r, "optuna_trial": t.number} for r in rows]
    return pd.DataFrame([r for rows in out.values() for r in rows])


def _setting(params: dict[str, Any], space: Space) -> tuple[dict[str, Any], int]:
    """The replay setting of an Optuna trial's params (a weight searched alone sets the
    other when its rows are made: ``Tuning.rows``) and its index in the threshold ladder."""
    s = {k: v for k, v in params.items() if k not in ("log_tau", "log_tau_index")}
    if "log_tau_index" in params:
        return s, int(params["log_tau_index"])
    return s, space.log_taus.index(params["log_tau"]) if "log_tau" in params else 0


def sweep_grid(space: Space) -> SweepGrid:
    """The space as a sweep grid, so ``sweep.summarise`` ranks the settings tried."""
    return SweepGrid(space.log_taus, {d.name: list(d.choices) for d in space.dims})


def study_table(study: Any) -> pd.DataFrame:
    """One row per Optuna trial: number, state, value, parameters, n, censored."""
    rows = []
    for t in study.trials:
        row = {"number": t.number, "state": t.state.name, "value": t.value}
        row |= {k: v for k, v in t.params.items() if k != "log_tau_index"}
        row |= t.user_attrs
        rows.append(row)
    return pd.DataFrame(rows)
