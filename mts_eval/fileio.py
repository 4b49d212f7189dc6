"""Writing outputs: atomically, and never over an existing file without ``force``."""

from __future__ import annotations

import fcntl
import hashlib
import os
import tempfile
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from functools import cache
from pathlib import Path
from typing import Any

from mts_eval.errors import MtsError, OutputExistsError


def atomic_write_bytes(path: Path, data: bytes, force: bool = False) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename; without
    ``force`` the rename never replaces a file (one made meanwhile by another process)."""
    path = Path(path)
    if path.exists() and not force:
        raise OutputExistsError(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        if force:
            os.replace(tmp, path)
        else:
            os.link(tmp, path)  # fails if path exists: a rename that does not replace
    except FileExistsError:
        raise OutputExistsError(path, " (written meanwhile by another process)") from None
    finally:
        Path(tmp).unlink(missing_ok=True)


def atomic_write_text(path: Path, text: str, force: bool = False) -> None:
    """Text form of ``atomic_write_bytes`` (UTF-8)."""
    atomic_write_bytes(path, text.encode(), force)


@contextmanager
def exclusive(path: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``path`` against other processes (and threads) that ask
    for it, through the sibling ``.<name>.lock`` file, which is removed when released.
    The lock dies with its process, so a killed run leaves none in force."""
    path = Path(path)
    lock = path.with_name(f".{path.name}.lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(lock, os.O_CREAT | os.O_RDWR, 0o644)
        fcntl.flock(fd, fcntl.LOCK_EX)
        try:
            if os.fstat(fd).st_ino == os.stat(lock).st_ino:
                break  # still the file on disk: not unlinked by a holder that just left
        except FileNotFoundError:
            pass
        os.close(fd)
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)
        os.close(fd)


def refuse_overlap(out: Path, inputs: list[Path]) -> None:
    """An output that is, lies inside or contains an input is refused: replacing it would
    delete what it was computed from."""
    o = Path(out).resolve()
    for p in inputs:
        i = Path(p).resolve()
        if o == i or o.is_relative_to(i) or i.is_relative_to(o):
            raise MtsError(
                f"the output {out} {'is' if o == i else 'overlaps'} the input {p}: "
                "choose an output folder outside the inputs"
            )


def to_toml(doc: dict[str, Any], where: str) -> str:
    """``doc`` as TOML (tomli_w: keys and strings quoted and escaped as TOML needs), with
    one error line naming ``where`` for a value TOML cannot hold (None, an object)."""
    import tomli_w

    try:
        return tomli_w.dumps(doc)
    except TypeError as err:
        raise MtsError(f"{where}: cannot write it as TOML ({err})") from None


_DIGESTS: dict[tuple[Any, ...], tuple[int, str]] = {}
SETTLED_NS = 2_000_000_000  # a file changed less than this long ago is hashed again


def spec_files(specs: Iterable[str | None]) -> dict[str, str]:
    """SHA-256 of each file the settings' specs name: a spec that is, or begins with, a
    file (a grid or rig file, ``arr.toml:cameras=plus``), and each ``model=FILE``
    parameter (``mask-moments:model=m.toml``). What a run continued later must find as
    it was: the code digest covers the built-in files, not these."""
    named = []
    for spec in filter(None, specs):
        head, _, rest = spec.partition(":")
        named.append(head)
        params = (item.partition("=") for item in rest.split(","))
        named += [value.strip() for key, _, value in params if key.strip() == "model"]
    return {n: digest(Path(n))[1] for n in named if n and Path(n).is_file()}


def digest(path: Path) -> tuple[int, str]:
    """Size in bytes and SHA-256 of a file (as ``sha256sum`` gives it), or of a folder's
    files (each one's relative name, then its bytes, in sorted order): what run.json
    records of each input, and what proves that a recording is still the one written.

    A digest is kept for this process while every file's device, inode, size and change
    times stay those it was computed from; files changed within ``SETTLED_NS`` of the
    computation are not kept (a change within the clock's tick keeps the times, as git's
    "racily clean" files), so a file changed since is always hashed again."""
    path = Path(path)
    folder = path.is_dir()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if folder else [path]
    stats = [f.stat() for f in files]
    key = (str(path.resolve()), folder, tuple(
        (str(f), s.st_dev, s.st_ino, s.st_size, s.st_mtime_ns, s.st_ctime_ns)
        for f, s in zip(files, stats, strict=True)
    ))  # fmt: skip
    if key in _DIGESTS:
        return _DIGESTS[key]
    started = time.time_ns()
    h, size = hashlib.sha256(), 0
    for f in files:
        if folder:
            h.update(str(f.relative_to(path)).encode())
        with f.open("rb") as fh:
            while chunk := fh.read(1 << 20):
                h.update(chunk)
                size += len(chunk)
    if all(max(s.st_mtime_ns, s.st_ctime_ns) < started - SETTLED_NS for s in stats):
        _DIGESTS[key] = size, h.hexdigest()
    return size, h.hexdigest()


CODE_SUFFIXES = (".py", ".toml", ".urdf", ".msg")
PACKAGE_ROOT = Path(__file__).resolve().parent


def code_digest(root: Path | None = None) -> str:
    """SHA-256 of mts-eval's own files (sources and package data, each one's name and
    bytes, in sorted order; compiled caches left out): which code made a result. The
    version number stays 0.1.0 while the code changes, so it cannot tell; every run.json
    records this, and a resumed simulation must be made by the code that began it.
    The installed package's (``root`` None) is computed once a process: the code it runs
    is the code it imported, and each simulated trial and .rrd asks for it."""
    return _package_digest() if root is None else _tree_digest(root)


@cache
def _package_digest() -> str:
    return _tree_digest(PACKAGE_ROOT)


def _tree_digest(root: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(p for p in root.rglob("*") if p.suffix in CODE_SUFFIXES and p.is_file()):
        h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes())
    return h.hexdigest()
