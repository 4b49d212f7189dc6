"""The inputs of a command: recordings, manifests and dataset folders, as TrialInputs."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from mts_eval.errors import MtsError
from mts_eval.fileio import digest
from mts_eval.layout.manifest import MANIFEST, TrialInput, read_manifest


def expand_inputs(args: list[str], trust_pickle: bool = False) -> list[TrialInput]:
    """Recordings, manifests and dataset folders (holding manifest.toml) as TrialInputs;
    ``trust_pickle`` allows .pickle trial files among them."""
    out: list[TrialInput] = []
    given: dict[Path, str] = {}  # each recording, resolved -> what gave it
    for a in args:
        p = Path(a)
        if p.name == MANIFEST or p.suffix == ".toml":
            more, source = _dataset(read_manifest(p)[1], p.parent), f"manifest {p}"
        elif p.is_dir() and (p / MANIFEST).exists():
            more, source = _dataset(read_manifest(p / MANIFEST)[1], p), f"manifest {p / MANIFEST}"
        else:
            more, source = [TrialInput(p)], "the command line"
        for i in more:
            _once(given, i.path, source)
        out += more
    out = _distinct_ids(out)
    return [replace(i, trust_pickle=trust_pickle) for i in out] if trust_pickle else out


def _once(given: dict[Path, str], path: Path, source: str) -> None:
    """Refuse a recording given twice (a dataset named twice, a manifest listing a file
    twice, overlapping globs): each time it would be replayed and counted again, and weigh
    double in every mean and pair, unsaid."""
    key = path.resolve()
    if key in given:
        by = f"{source}, both times" if given[key] == source else f"{given[key]} and {source}"
        raise MtsError(
            f"{path}: given twice (by {by}): its trial would count twice in every mean and "
            "pair; give each recording once"
        )
    given[key] = source


def refuse_same_content(inputs: list[TrialInput]) -> None:
    """Refuse two inputs that hold the same bytes (a recording copied under another name,
    a dataset beside its copy): as with one given twice, its trial would count twice.
    The digests are those run.json records (``fileio.digest``, kept for the process)."""
    seen: dict[str, Path] = {}
    for i in inputs:
        if not i.path.exists():
            continue  # said when it is read
        size, sha = digest(i.path)
        if not size:
            continue  # empty: it fails alone when read, and the batch goes on
        if sha in seen:
            raise MtsError(
                f"{i.path} and {seen[sha]} hold the same bytes (sha256 {sha[:12]}...): its "
                "trial would count twice in every mean and pair; give the recording once"
            )
        seen[sha] = i.path


def _dataset(inputs: list[TrialInput], folder: Path) -> list[TrialInput]:
    return [replace(i, dataset=folder.resolve().name) for i in inputs]


def _distinct_ids(inputs: list[TrialInput]) -> list[TrialInput]:
    """When datasets share trial ids (every simulated dataset has t0000-3dmts), every
    trial of those datasets becomes ``<dataset>/<id>``, so that no two trials are merged,
    or paired, across datasets."""
    seen: dict[str, set[str | None]] = {}
    for i in inputs:
        if "trial_id" in i.overrides:
            seen.setdefault(i.overrides["trial_id"], set()).add(i.dataset)
    clash = {d for sets in seen.values() if len(sets) > 1 for d in sets}
    return [
        replace(i, overrides={**i.overrides, "trial_id": f"{i.dataset}/{i.overrides['trial_id']}"})
        if i.dataset in clash and "trial_id" in i.overrides
        else i
        for i in inputs
    ]
