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
from mts_eval.fileio import atomic_write_text

MANIFEST = "manifest.toml"


@dataclass(frozen=True)
class TrialInput:
    """One recording to import and what the manifest says about it."""

    path: Path
    overrides: dict[str, Any] = field(default_factory=dict)
    rig: str | None = None


def read_manifest(path: Path) -> tuple[dict[str, Any], list[TrialInput]]:
    """The manifest's header fields and its trials, paths resolved."""
    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise MtsError(f"manifest {path}: {type(err).__name__}: {err}") from None
    trials = doc.pop("trials", [])
    rig = doc.get("rig")
    if isinstance(rig, str) and rig.endswith(".toml") and not Path(rig).is_absolute():
        rig = str(path.parent / rig)  # a profile file beside the manifest
    if not isinstance(trials, list):
        raise MtsError(f"manifest {path}: 'trials' must be an array of tables")
    out = []
    for n, entry in enumerate(trials):
        if "recording" not in entry:
            raise MtsError(f"manifest {path}: trial #{n} has no 'recording'")
        rec = path.parent / entry.pop("recording")
        out.append(TrialInput(rec, entry, rig))
    return doc, out


def write_manifest(
    path: Path, header: dict[str, Any], trials: list[dict[str, Any]], force: bool = False
) -> None:
    """Write a manifest (a small TOML writer: strings, numbers, bools, flat tables)."""
    lines = [f"{k} = {_toml(v)}" for k, v in header.items()]
    for t in trials:
        lines += ["", "[[trials]]"]
        lines += [f"{k} = {_toml(v)}" for k, v in t.items()]
    atomic_write_text(path, "\n".join(lines) + "\n", force)


def _toml(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml(x)}" for k, x in v.items()) + " }"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    raise MtsError(f"cannot write {type(v).__name__} value {v!r} to a manifest")


def expand_inputs(args: list[str]) -> list[TrialInput]:
    """Recordings, manifests and dataset folders (holding manifest.toml) as TrialInputs."""
    out: list[TrialInput] = []
    for a in args:
        p = Path(a)
        if p.name == MANIFEST or p.suffix == ".toml":
            out += read_manifest(p)[1]
        elif p.is_dir() and (p / MANIFEST).exists():
            out += read_manifest(p / MANIFEST)[1]
        else:
            out.append(TrialInput(p))
    return out
