"""Replay of many trials: each read and evaluated in a process (or on Dask), failures
listed, results in input order."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from mts_eval.errors import MtsError
from mts_eval.importers import RigProfile, TrialInput
from mts_eval.parallel import Progress, parallel_map
from mts_eval.replay.config import ReplayConfig
from mts_eval.replay.evaluate import evaluate
from mts_eval.replay.extract import extract


@dataclass
class BatchResult:
    """Replay of many trials: per-trial metrics, per-step rows, and the failures."""

    trials: list[dict[str, Any]]
    steps: list[dict[str, Any]]
    failed: list[dict[str, str]]
    notes: list[str] = field(default_factory=list)  # of the batch: tasks run again


def _replay_one(args: tuple[TrialInput, RigProfile | None, ReplayConfig, bool, int]) -> Any:
    inp, rig, config, strict, threads = args
    try:
        data = extract(inp, rig, config.segmenter, (), strict, config.estimator, threads)
    except MtsError as err:
        return failure(inp.path, "read", err)
    try:
        ev = evaluate(data, config)
    except MtsError as err:
        return failure(inp.path, "evaluate", err)
    n = len(ev.steps["t_ns"])
    rows = [
        {
            "trial": data.trial_id,
            "method": data.method,
            "step": k,
            **{key: _scalar(v[k]) for key, v in ev.steps.items()},
        }
        for k in range(n)
    ]
    return ev.metrics, rows


def failure(path: Any, stage: str, err: MtsError) -> dict[str, str]:
    """One failed trial: its recording, the stage that failed (read: reading and
    segmenting; evaluate: the method; sweep; rerun; process: its worker process died),
    the error's one line and, for an error of a named kind, its ``kind``."""
    out = {"recording": str(path), "stage": stage, "error": located(path, err)}
    return out | ({"kind": err.kind} if err.kind else {})


def worker_died(task: tuple[Any, ...], why: str) -> dict[str, str]:
    """The failure of a trial (a task whose first item is its TrialInput) whose worker
    process died (``parallel_map``'s ``died``)."""
    return failure(task[0].path, "process", MtsError(f"the process reading it died: {why}"))


def located(path: Any, err: MtsError) -> str:
    """The error's line, prefixed with the recording unless it already names it."""
    text = str(err)
    return text if str(path) in text else f"{path}: {text}"


def _scalar(v: Any) -> Any:
    return v.item() if hasattr(v, "item") else v


def replay_batch(
    inputs: list[TrialInput],
    rig: RigProfile | None,
    config: ReplayConfig,
    jobs: int = 1,
    dask: str | None = None,
    strict: bool = False,
    progress: Progress | None = None,
    threads: int = 1,
) -> BatchResult:
    """Replay every input (``rig`` None: each with its manifest's rig); a failing trial
    is listed and the others go on. ``strict``: a dropped capture fails its trial.
    ``threads``: those segmenting each capture's images in a worker."""
    out = BatchResult([], [], [])
    tasks = [(i, rig, config, strict, threads) for i in inputs]
    ids = DistinctIds()
    results = parallel_map(_replay_one, tasks, jobs, dask, progress, worker_died, out.notes.append)
    for inp, res in zip(inputs, results, strict=True):
        if isinstance(res, dict):
            out.failed.append(res)
            continue
        ids.add(str(res[0]["trial"]), inp.path)
        out.trials.append(res[0])
        out.steps += res[1]
    return out


class DistinctIds:
    """The trial ids of a batch: two recordings under one id would be merged in every
    table, plot and pair, so a second one is refused."""

    def __init__(self) -> None:
        self.where: dict[str, str] = {}

    def add(self, trial_id: str, path: Any) -> None:
        if trial_id in self.where and self.where[trial_id] != str(path):
            raise MtsError(
                f"trial id {trial_id!r} is both {self.where[trial_id]} and {path}: give them "
                "distinct trial_id values (in a manifest), or replay them apart"
            )
        self.where[trial_id] = str(path)
