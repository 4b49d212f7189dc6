"""Output folders: written whole into a temporary folder, then renamed into place, with a
``run.json`` that records how to regenerate everything in it."""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import sys
import tempfile
from collections.abc import Callable
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from mts_eval.errors import OutputExistsError
from mts_eval.fileio import exclusive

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


def _hash_path(path: Path) -> tuple[int, str]:
    h, size = hashlib.sha256(), 0
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for f in files:
        if path.is_dir():
            h.update(str(f.relative_to(path)).encode())
        with f.open("rb") as fh:
            while chunk := fh.read(1 << 20):
                h.update(chunk)
                size += len(chunk)
    return size, h.hexdigest()


def provenance(params: dict[str, Any], inputs: list[Path]) -> dict[str, Any]:
    """The command, parameters, versions, and each input's path, size and sha256."""
    versions: dict[str, str | None] = {}
    for pkg in PACKAGES:
        try:
            versions[pkg] = version(pkg)
        except PackageNotFoundError:
            versions[pkg] = None
    files = []
    for p in inputs:
        if p.exists():
            size, digest = _hash_path(p)
            files.append({"path": str(p), "size": size, "sha256": digest})
        else:
            files.append({"path": str(p), "size": None, "sha256": None})
    return {
        "command": ["mts-eval", *sys.argv[1:]],
        "parameters": params,
        "versions": versions,
        "python": platform.python_version(),
        "inputs": files,
    }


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
