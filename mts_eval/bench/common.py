"""Shared shape of a benchmark figure."""

from __future__ import annotations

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
