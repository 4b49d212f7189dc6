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
