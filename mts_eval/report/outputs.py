"""Output folders: written whole into a temporary folder, then renamed into place, with a
``run.json`` that records how to regenerate everything in it."""

from __future__ import annotations

import json
import os
import platform
import shutil
import sys
import tempfile
from collections.abc import Callable
from functools import cache
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from mts_eval.errors import OutputExistsError
from mts_eval.fileio import code_digest, digest, exclusive

PACKAGES = (
    "mts-eval",
    "numpy",
    "numba",
    "pandas",
    "opencv-python-headless",
    "rosbags",
    "mcap",
    "pin",
    "rerun-sdk",
    "click",
    "pyarrow",
    "matplotlib",
    "scipy",
    "optuna",
    "onnxruntime",
)


def provenance(params: dict[str, Any], inputs: list[Path]) -> dict[str, Any]:
    """The command, parameters, versions, the SHA-256 of mts-eval's own files
    (``code_digest``: the version number does not change with the code), and each
    input's path, size and sha256."""
    files = []
    for p in inputs:
        if p.exists():
            size, sha256 = digest(p)
            files.append({"path": str(p), "size": size, "sha256": sha256})
        else:
            files.append({"path": str(p), "size": None, "sha256": None})
    return {
        "command": ["mts-eval", *sys.argv[1:]],
        "parameters": params,
        "versions": dict(_versions()),
        "code": code_digest(),
        "python": platform.python_version(),
        "inputs": files,
    }


@cache
def _versions() -> tuple[tuple[str, str | None], ...]:
    """Each of PACKAGES' installed version (None: not installed), read once a process
    (``importlib.metadata`` parses each package's METADATA: about 40 ms for all)."""
    out: list[tuple[str, str | None]] = []
    for pkg in PACKAGES:
        try:
            out.append((pkg, version(pkg)))
        except PackageNotFoundError:
            out.append((pkg, None))
    return tuple(out)


def write_dir(out: Path, force: bool, fill: Callable[[Path], None]) -> None:
    """Create ``out`` atomically: ``fill`` writes into a temporary sibling folder, which
    then replaces ``out``. An existing ``out`` is refused without ``force``; the check and
    the rename happen under one lock, so of two runs writing one ``out`` exactly one wins
    (without ``force``) and nothing is mixed."""
    out = Path(out)
    if out.exists() and not force:
        raise OutputExistsError(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}."))
    try:
        fill(tmp)
        with exclusive(out):
            _move_into_place(tmp, out, force)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _move_into_place(tmp: Path, out: Path, force: bool) -> None:
    if not out.exists():
        os.rename(tmp, out)
    elif not force:
        raise OutputExistsError(out, " (written meanwhile by another run)")
    else:
        old = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.old."))
        os.replace(out, old / out.name)
        os.rename(tmp, out)
        shutil.rmtree(old, ignore_errors=True)


def write_json(path: Path, doc: Any) -> None:
    path.write_text(json.dumps(doc, indent=2, default=str) + "\n")


def rrd_name(trial_id: str) -> str:
    """The .rrd file name of a trial (a ``<dataset>/<id>`` id without its slash)."""
    return f"{trial_id.replace('/', '__')}.rrd"
