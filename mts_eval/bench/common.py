"""Shared shape of a benchmark figure, and the allocator every run is made with."""

from __future__ import annotations

import ctypes
import ctypes.util
import time
from collections.abc import Callable
from typing import Any

Figures = dict[str, dict[str, Any]]


def figure(value: float, unit: str, goal: str) -> dict[str, Any]:
    """One entry of reports/bench.json."""
    return {"value": round(float(value), 4), "unit": unit, "goal": goal}


def best_of(fn: Callable[[], object], repeats: int, number: int) -> float:
    """Best mean seconds per call over ``repeats`` runs of ``number`` calls."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best


def interleaved_best(
    fns: dict[str, tuple[Callable[[], object], int]], repeats: int
) -> dict[str, float]:
    """Best mean seconds per call of each ``name: (fn, number)``, the functions timed in
    turn within each of ``repeats`` rounds: a ratio of two of them compares runs made
    under the same conditions, not at different moments of a noisy machine."""
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(repeats):
        for name, (fn, number) in fns.items():
            best[name] = min(best[name], best_of(fn, 1, number))
    return best


MMAP_THRESHOLD_MIB = 32  # glibc's largest dynamic value


def fix_allocator() -> float:
    """Fix glibc's mmap and trim thresholds (``mallopt``; MiB set, 0 where the C library
    is not glibc). By default glibc raises them after freeing a large block, and a process
    that has (building a colour table, say) allocates message-sized buffers from its heap
    instead of mapping each one: rosbags' reading, the references of the import and
    replay figures, then took 56 instead of 78 ms (ROS 1) and 110 instead of 210 ms
    (MCAP). Fixed, the references do not depend on what the process ran before."""
    name = ctypes.util.find_library("c")
    libc = ctypes.CDLL(name) if name else None
    mallopt = getattr(libc, "mallopt", None)
    if mallopt is None:
        return 0.0
    m_trim_threshold, m_mmap_threshold = -1, -3
    ok = mallopt(m_mmap_threshold, MMAP_THRESHOLD_MIB << 20)
    ok &= mallopt(m_trim_threshold, 2 * MMAP_THRESHOLD_MIB << 20)
    return float(MMAP_THRESHOLD_MIB) if ok else 0.0
