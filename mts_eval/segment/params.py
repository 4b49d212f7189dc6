"""Checks of a segmenter spec's parameters: a value out of its range, of the wrong kind
(a fraction where a pixel count is meant), or not finite is one error line naming the
spec, before any image is read. Unchecked, ``log_tau=nan`` scored every image p = 0 and
``hsv-threshold:h_lo=-5`` ended the command with a traceback."""

from __future__ import annotations

import math
from numbers import Real
from typing import Any

from mts_eval.errors import MtsError


def _real(value: Any) -> bool:
    return isinstance(value, Real) and not isinstance(value, bool)


def number(spec: str, name: str, value: Any, lo: float = -math.inf) -> float:
    """``value`` as a finite float of at least ``lo``."""
    if not _real(value) or not math.isfinite(value) or value < lo:
        at_least = "" if lo == -math.inf else f" >= {lo:g}"
        raise MtsError(f"{spec}: {name} must be a finite number{at_least}, got {value!r}")
    return float(value)


def whole(spec: str, name: str, value: Any, lo: int, hi: int | None = None) -> int:
    """``value`` as an int from ``lo`` to ``hi`` (5 or 5.0; not 5.5)."""
    if (
        not _real(value)
        or not float(value).is_integer()
        or value < lo
        or (hi is not None and value > hi)
    ):
        span = f"from {lo} to {hi}" if hi is not None else f">= {lo}"
        raise MtsError(f"{spec}: {name} must be a whole number {span}, got {value!r}")
    return int(value)


def flag(spec: str, name: str, value: Any) -> bool:
    """``value`` as a bool (true/false, yes/no, on/off, 1/0)."""
    if isinstance(value, bool) or value in (0, 1):
        return bool(value)
    raise MtsError(f"{spec}: {name} must be true or false, got {value!r}")
