"""Shared shape of a benchmark figure."""

from __future__ import annotations

from typing import Any

Figures = dict[str, dict[str, Any]]


def figure(value: float, unit: str, goal: str) -> dict[str, Any]:
    """One entry of reports/bench.json."""
    return {"value": round(float(value), 4), "unit": unit, "goal": goal}
