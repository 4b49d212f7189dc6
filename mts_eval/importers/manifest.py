"""Datasets: ``manifest.toml`` lists recordings with method and condition.

    name = "demo"
    rig = "harvey-2019"
    [[trials]]
    recording = "recordings/t0000.bag"   # relative to the manifest's folder
    trial_id = "t0000"
    method = "3dmts"
    condition = { theta = 45.0, w1 = 1.0, w2 = 0.0 }

Manifest values override metadata embedded in the recording.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from mts_eval.errors import MtsError
from mts_eval.fileio import atomic_write_text
from mts_eval.model import METHODS
from mts_eval.schema import check_keys, matches, type_name

MANIFEST = "manifest.toml"
# header fields, and per trial what it may set (each overrides the recording's metadata)
HEADER: dict[str, Any] = {"name": str, "rig": str, "grid": str, "seed": int, "format": str}
HEADER |= {"about": str, "description": str, "trials": list}
TRIAL: dict[str, Any] = {"recording": str, "trial_id": str, "method": str, "condition": dict}
TRIAL |= {"geometry": str, "segmenter": str, "params": dict, "stop_reason": str, "notes": list}
TRIAL |= {"scene": dict, "seed": int}


def _check(where: str, doc: dict[str, Any], schema: dict[str, Any]) -> None:
    """Known keys only, each of its type."""
    check_keys(where, doc, schema)
    for key, value in doc.items():
        if not matches(value, schema[key]):
            raise MtsError(f"{where}: {key!r} must be {type_name(schema[key])}, got {value!r}")


@dataclass(frozen=True)
class TrialInput:
    """One recording to import and what the manifest says about it."""

    path: Path
    overrides: dict[str, Any] = field(default_factory=dict)
    rig: str | None = None
    trust_pickle: bool = False  # the user allowed .pickle files (they run code when loaded)
    dataset: str | None = None  # the folder name of the manifest that lists it


def read_manifest(path: Path) -> tuple[dict[str, Any], list[TrialInput]]:
    """The manifest's header fields and its trials, paths resolved."""
    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise MtsError(f"manifest {path}: {type(err).__name__}: {err}") from None
    _check(f"manifest {path}", doc, HEADER)
    trials = doc.pop("trials", [])
    rig = doc.get("rig")
    if isinstance(rig, str) and rig.endswith(".toml") and not Path(rig).is_absolute():
        rig = str(path.parent / rig)  # a profile file beside the manifest
    out = []
    for n, entry in enumerate(trials):
        where = f"manifest {path}: trial #{n}"
        if not isinstance(entry, dict):
            raise MtsError(f"{where}: must be a table ([[trials]])")
        _check(where, entry, TRIAL)
        if "recording" not in entry:
            raise MtsError(f"{where} has no 'recording'")
        if entry.get("method", METHODS[0]) not in METHODS:
            raise MtsError(f"{where}: method must be one of {METHODS}, got {entry['method']!r}")
        rec = path.parent / entry.pop("recording")
        out.append(TrialInput(rec, entry, rig))
    return doc, out


def write_manifest(
    path: Path, header: dict[str, Any], trials: list[dict[str, Any]], force: bool = False
) -> None:
    """Write a manifest: the header's fields, then one ``[[trials]]`` table per trial."""
    atomic_write_text(path, to_toml({**header, "trials": trials}, str(path)), force)


def to_toml(doc: dict[str, Any], where: str) -> str:
    """``doc`` as TOML (tomli_w: keys and strings quoted and escaped as TOML needs), with
    one error line naming ``where`` for a value TOML cannot hold (None, an object)."""
    import tomli_w

    try:
        return tomli_w.dumps(doc)
    except TypeError as err:
        raise MtsError(f"{where}: cannot write it as TOML ({err})") from None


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
