"""The stopping rule (paper section III-B; the authors' queue variant from their code).

Continue while ``mean(|grad f| over the last W steps) > eps`` and ``p_ref < p_max`` and
``k < k_max``. Two ways to form the window mean at step k:

- ``queue_init=None`` (paper): the mean of the last ``min(W, k+1)`` norms, the current
  one included.
- ``queue_init=c`` (authors' code): a queue of W values initialised to c (50 or 1e5);
  the mean is taken *before* the current norm is pushed, so it covers steps k-W..k-1,
  padded with c.

The authors also stopped when every difference was 0 (nothing seen by any pair); that is
``stop_on_zero_differences``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import NDArray


@dataclass(frozen=True)
class StopDecision:
    """Whether to stop at a step, why (``p_max``, ``gradient``, ``k_max``, ``no_target``),
    and the window mean the decision used."""

    stop: bool
    reason: str | None
    window_mean: float


@dataclass(frozen=True)
class StoppingRule:
    """Stopping parameters; ``decide`` applies them at step k."""

    eps: float = 1.5
    p_max: float = 0.4
    k_max: int = 125
    window: int = 5
    queue_init: float | None = None
    stop_on_zero_differences: bool = False

    def window_mean(self, norms: Sequence[float]) -> float:
        """Mean gradient norm for the decision at step ``len(norms) - 1``."""
        if self.queue_init is None:
            return float(np.mean(norms[-self.window :]))
        past = [self.queue_init] * self.window + list(norms[:-1])
        return float(np.mean(past[-self.window :]))

    def decide(self, norms: Sequence[float], p_ref: float, all_zero: bool = False) -> StopDecision:
        """Decide at step ``k = len(norms) - 1`` given the gradient norms of steps 0..k."""
        k = len(norms) - 1
        mean = self.window_mean(norms)
        if p_ref >= self.p_max:
            return StopDecision(True, "p_max", mean)
        if self.stop_on_zero_differences and all_zero:
            return StopDecision(True, "no_target", mean)
        if mean <= self.eps:
            return StopDecision(True, "gradient", mean)
        if k >= self.k_max:
            return StopDecision(True, "k_max", mean)
        return StopDecision(False, None, mean)


def window_means(
    rule: StoppingRule, norms: Sequence[float] | NDArray[np.float64]
) -> NDArray[np.float64]:
    """``rule.window_mean`` at every step of a recorded sequence, at once."""
    x = np.asarray(norms, dtype=np.float64)
    w = rule.window
    if rule.queue_init is not None:
        past = np.concatenate([np.full(w, rule.queue_init), x[:-1]])
        return np.asarray(sliding_window_view(past, w).mean(axis=1)[: x.size], np.float64)
    head = [float(np.mean(x[: k + 1])) for k in range(min(w - 1, x.size))]
    full = sliding_window_view(x, w).mean(axis=1) if x.size >= w else np.zeros(0)
    return np.concatenate([head, full])


def first_stop(
    rule: StoppingRule,
    norms: Sequence[float] | NDArray[np.float64],
    p_refs: Sequence[float] | NDArray[np.float64],
    all_zero: Sequence[bool] | NDArray[np.bool_] | None = None,
    means: NDArray[np.float64] | None = None,
) -> tuple[int, str] | None:
    """The first step at which ``rule`` stops over a recorded sequence, and why (the
    reasons in ``decide``'s order). ``None`` when it never stops within the sequence (a
    replay of it is censored). ``means``: ``window_means(rule, norms)`` if known."""
    means = window_means(rule, norms) if means is None else means
    zero = np.zeros(means.size, bool) if all_zero is None else np.asarray(all_zero, bool)
    reasons = {
        "p_max": np.asarray(p_refs, dtype=np.float64) >= rule.p_max,
        "no_target": zero & rule.stop_on_zero_differences,
        "gradient": means <= rule.eps,
        "k_max": np.arange(means.size) >= rule.k_max,
    }
    stops = np.flatnonzero(np.logical_or.reduce(list(reasons.values())))
    if stops.size == 0:
        return None
    k = int(stops[0])
    return k, next(name for name, hit in reasons.items() if hit[k])


def undecided_step(
    rule: StoppingRule,
    norms: Sequence[float] | NDArray[np.float64],
    p_refs: Sequence[float] | NDArray[np.float64],
    found: tuple[int, str] | None,
) -> int | None:
    """The first step before the rule's stop (anywhere, if it never stops) whose decision
    is not known: p_ref is NaN there, or a norm in its window is (a step without a
    gradient, e.g. one the log lacks) and the window's mean could be <= eps (with 0 for
    the unknown norms it is). The rule might have stopped there, so a stop found later
    is not the rule's. None: every decision up to the stop is known."""
    x, p = np.asarray(norms, np.float64), np.asarray(p_refs, np.float64)
    if np.isfinite(x).all() and np.isfinite(p).all():  # every decision is known
        return None
    lowest = window_means(rule, np.nan_to_num(x, nan=0.0))
    blind = ~np.isfinite(window_means(rule, x)) & (lowest <= rule.eps) | ~np.isfinite(p)
    steps = np.flatnonzero(blind[: len(blind) if found is None else found[0]])
    return int(steps[0]) if steps.size else None
