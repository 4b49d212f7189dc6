"""The inputs of a command: recordings, manifests and dataset folders, as TrialInputs."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from mts_eval.layout.manifest import MANIFEST, TrialInput, read_manifest


def expand_inputs(args: list[str], trust_pickle: bool = False) -> list[TrialInput]:
    """Recordings, manifests and dataset folders (holding manifest.toml) as TrialInputs;
    ``trust_pickle`` allows .pickle trial files among them."""
    out: list[TrialInput] = []
    for a in args:
        p = Path(a)
        if p.name == MANIFEST or p.suffix == ".toml":
            out += _dataset(read_manifest(p)[1], p.parent)
        elif p.is_dir() and (p / MANIFEST).exists():
            out += _dataset(read_manifest(p / MANIFEST)[1], p)
        else:
            out.append(TrialInput(p))
    out = _distinct_ids(out)
    return [replace(i, trust_pickle=trust_pickle) for i in out] if trust_pickle else out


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
