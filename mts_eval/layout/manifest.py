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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mts_eval.errors import MtsError
from mts_eval.fileio import atomic_write_text, to_toml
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
    # the SHA-256 the recording had when it was replayed: re-read from a replay folder, it
    # must still have it (``importers.open_input``)
    replayed: str | None = None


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
