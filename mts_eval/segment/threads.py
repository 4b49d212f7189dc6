"""Numba's threads for segmenting the images of one capture at once (``--threads``).

Numba's parallel kernels run on a threading layer; of the three, only Intel TBB is safe
both in a process that later forks (a ``--jobs`` pool, a task run again alone) and from
several Python threads at once (GNU OpenMP is not fork-safe; numba's own workqueue is not
thread-safe, and its workers sleep between calls: 1.1 against 1.8 times one thread on a
capture of nine 224 x 224 images). TBB's wheel puts its library where the loader does not
look (numba issue 6108), so it is loaded here, from the files the ``tbb`` distribution
lists, before numba first asks for it.
"""

from __future__ import annotations

import ctypes
import importlib
from functools import cache
from importlib import metadata

import numba

LAYER = "tbb"


def max_threads() -> int:
    """The most threads a parallel kernel may run on (numba's NUMBA_NUM_THREADS: the
    machine's cores unless set)."""
    return int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]


@cache
def parallel_layer() -> str | None:
    """Why numba's kernels cannot run on several threads here, or None when they can
    (TBB loaded and chosen as numba's threading layer)."""
    try:
        files = metadata.files("tbb") or []
    except metadata.PackageNotFoundError:
        return "Intel TBB is not installed (pip install tbb)"
    libs = [f for f in files if f.name == "libtbb.so.12"]
    if not libs:
        return "the tbb distribution holds no libtbb.so.12 (not Linux?)"
    try:
        ctypes.CDLL(str(libs[0].locate()), mode=ctypes.RTLD_GLOBAL)
        importlib.import_module("numba.np.ufunc.tbbpool")  # numba's TBB layer, now loadable
    except (OSError, ImportError) as err:
        return f"Intel TBB could not be loaded: {err}"
    numba.config.THREADING_LAYER = LAYER  # type: ignore[attr-defined]
    return None


def parallel_ready(threads: int) -> bool:
    """Whether a kernel may run on ``threads`` (> 1) threads: TBB loaded, and no other
    threading layer started before it."""
    if parallel_layer() is not None or threads > max_threads():
        return False
    try:
        return bool(numba.threading_layer() == LAYER)
    except ValueError:  # no layer started yet: the first parallel kernel starts TBB
        return True
