"""Importers: any recording + a rig profile -> the model (Trial, Step).

``open_trial`` picks the reader by the file's kind; nothing past this package knows what a
bag is.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mts_eval.errors import MtsError
from mts_eval.fileio import digest
from mts_eval.importers.authors import AuthorsTrial
from mts_eval.importers.build import RecordingTrial
from mts_eval.importers.inputs import expand_inputs, refuse_same_content
from mts_eval.layout.manifest import TrialInput, read_manifest
from mts_eval.layout.rig import RigProfile, get_rig, rig_names

__all__ = [
    "AuthorsTrial",
    "RecordingTrial",
    "RigProfile",
    "TrialInput",
    "expand_inputs",
    "get_rig",
    "input_rig",
    "open_input",
    "open_trial",
    "read_manifest",
    "refuse_same_content",
    "rig_assumed",
    "rig_names",
]


DEFAULT_RIG = "harvey-2019"


def input_rig(inp: TrialInput, rig: RigProfile | None) -> RigProfile:
    """The rig a trial is read with: ``rig`` when one was chosen, else the one its
    manifest names, else the default (harvey-2019)."""
    return rig if rig is not None else get_rig(inp.rig or DEFAULT_RIG)


def rig_assumed(inp: TrialInput, rig: RigProfile | None) -> dict[str, str]:
    """What ``input_rig`` assumed, for a warning line: the default rig where none was
    chosen or named (else nothing)."""
    return {} if rig is not None or inp.rig else {"rig": f"{DEFAULT_RIG} (none chosen or named)"}


def verify_replayed(inp: TrialInput) -> None:
    """MtsError when an input re-read from a replay folder is no longer the recording that
    was replayed (its SHA-256 is not the one run.json kept)."""
    if inp.replayed is not None and digest(inp.path)[1] != inp.replayed:
        raise MtsError(
            f"{inp.path}: changed since it was replayed (its SHA-256 is not the replay "
            "folder's run.json's): its images are not those the results were computed "
            "from; replay it again"
        )


def open_input(
    inp: TrialInput, rig: RigProfile | None, verify: bool = True
) -> RecordingTrial | AuthorsTrial:
    """``open_trial`` for one input: its rig (see ``input_rig``), overrides and trust;
    with ``verify``, an input re-read from a replay folder must be the recording that was
    replayed (``verify_replayed``: a pass over its bytes)."""
    if verify:
        verify_replayed(inp)
    return open_trial(inp.path, input_rig(inp, rig), inp.overrides, inp.trust_pickle)


def open_trial(
    path: str | Path,
    rig: RigProfile,
    overrides: dict[str, Any] | None = None,
    trust_pickle: bool = False,
) -> RecordingTrial | AuthorsTrial:
    """A trial source for any supported file: bag, bag folder, MCAP, .mat or .pickle."""
    p = Path(path)
    if p.suffix in (".mat", ".pickle", ".pkl"):
        return AuthorsTrial(p, rig, overrides, trust_pickle)
    return RecordingTrial(p, rig, overrides)
