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


def first_stop(
    rule: StoppingRule,
    norms: Sequence[float],
    p_refs: Sequence[float],
    all_zero: Sequence[bool] | None = None,
) -> tuple[int, str] | None:
    """The first step at which ``rule`` stops over a recorded sequence, and why.

    ``None`` when it never stops within the sequence (a replay of it is censored).
    """
    zeros = list(all_zero) if all_zero is not None else [False] * len(norms)
    for k in range(len(norms)):
        d = rule.decide(norms[: k + 1], p_refs[k], zeros[k])
        if d.stop:
            return k, str(d.reason)
    return None
