"""Finite differences across the array and the least-squares gradient (paper eqs. 3-8).

Two forms, both named in every output:

- ``paper``: ``df_i = (f_i - f_ref) / h_i`` with ``h_i = |v_i|`` (eq. 5), then eq. 8.
- ``relative`` (the authors' code): ``delta_i = w_s (p_i - p_ref)/p_ref
  + w_m (m_i - m_ref)/m_ref`` when ``p_i > 0`` and ``p_ref > 0`` (else 0), then
  ``d_i = delta_i / h_i`` and ``grad = pinv(U) d``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

GradientForm = Literal["paper", "relative"]
GRADIENT_FORMS: tuple[str, ...] = ("paper", "relative")


@dataclass(frozen=True)
class GradientEstimate:
    """Result of eq. 8: ``grad_f`` (3,), the residual ``|U grad_f - df|``, the differences."""

    grad_f: NDArray[np.float64]
    residual: float
    differences: NDArray[np.float64]

    @property
    def norm(self) -> float:
        """``|grad_f|``, the quantity the stopping rule averages."""
        return float(np.linalg.norm(self.grad_f))


def directions(
    offsets: ArrayLike, ref_index: int, use: Sequence[int] | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.intp]]:
    """Unit directions ``U`` (rows ``u_i = v_i/|v_i|``, eq. 7), step sizes ``h_i = |v_i|``
    and the indices of the non-reference cameras, in camera order (only those in ``use``,
    a camera subset, when given)."""
    v = np.asarray(offsets, dtype=np.float64)
    pool = range(v.shape[0]) if use is None else sorted(use)
    others = np.array([i for i in pool if i != ref_index], dtype=np.intp)
    rel = v[others] - v[ref_index]
    h = np.linalg.norm(rel, axis=1)
    return rel / h[:, None], h, others


def forward_differences(
    f: ArrayLike, ref_index: int, h: NDArray[np.float64], others: NDArray[np.intp]
) -> NDArray[np.float64]:
    """Eq. 5: ``df_i = (f_i - f_ref) / h_i`` for every non-reference camera.

    ``f`` may carry leading batch axes: shape (..., n) gives (..., n-1).
    """
    fa = np.asarray(f, dtype=np.float64)
    return (fa[..., others] - fa[..., ref_index, None]) / h


def _relative(
    x: NDArray[np.float64], ref_index: int, others: NDArray[np.intp]
) -> NDArray[np.float64]:
    ref = x[..., ref_index, None]
    xi = x[..., others]
    ok = (xi > 0) & (ref > 0)
    safe_ref = np.where(ref > 0, ref, 1.0)
    return np.asarray(np.where(ok, (xi - ref) / safe_ref, 0.0), dtype=np.float64)


def relative_differences(
    p: ArrayLike,
    ref_index: int,
    h: NDArray[np.float64],
    others: NDArray[np.intp],
    w_s: float = 1.0,
    m: ArrayLike | None = None,
    w_m: float = 0.0,
) -> NDArray[np.float64]:
    """The authors' relative differences ``d_i = delta_i / h_i`` (see module docstring).

    Zero wherever ``p_i`` or ``p_ref`` is 0 (no NaN, no warning); the manipulability
    term is likewise zero where ``m_i`` or ``m_ref`` is 0 or m is not given.
    """
    delta = w_s * _relative(np.asarray(p, dtype=np.float64), ref_index, others)
    if m is not None and w_m != 0.0:
        pa = np.asarray(p, dtype=np.float64)
        detected = (pa[..., others] > 0) & (pa[..., ref_index, None] > 0)
        dm = _relative(np.asarray(m, dtype=np.float64), ref_index, others)
        delta = delta + w_m * np.where(detected, dm, 0.0)
    return np.asarray(delta / h, dtype=np.float64)


def least_squares_gradient(U: NDArray[np.float64], df: ArrayLike) -> GradientEstimate:
    """Eq. 8: ``grad_f* = argmin |U g - df|`` by ``lstsq`` (no explicit inverse).

    ``df`` of shape (n-1,) gives ``grad_f`` (3,); of shape (K, n-1) gives (K, 3) with
    one residual per row.
    """
    d = np.asarray(df, dtype=np.float64)
    sol, *_ = np.linalg.lstsq(U, d.T, rcond=None)
    grad = np.asarray(sol.T, dtype=np.float64)
    residual = np.linalg.norm(grad @ U.T - d, axis=-1)
    return GradientEstimate(
        grad_f=grad, residual=residual if d.ndim > 1 else float(residual), differences=d
    )


def estimate_gradient(
    offsets: ArrayLike,
    ref_index: int,
    p: ArrayLike,
    m: ArrayLike | None = None,
    w1: float = 1.0,
    w2: float = 0.0,
    form: GradientForm = "paper",
    use: Sequence[int] | None = None,
) -> GradientEstimate:
    """Gradient of ``f = w1 p + w2 m`` at the reference camera from one capture.

    ``p`` and ``m`` hold one value per camera (camera order, reference included) on
    their last axis; leading axes are a batch (e.g. the steps of a trial), solved at once.
    ``use`` restricts the differences to a camera subset.
    """
    U, h, others = directions(offsets, ref_index, use)
    pa = np.asarray(p, dtype=np.float64)
    if form == "paper":
        ma = np.zeros_like(pa) if m is None else np.asarray(m, dtype=np.float64)
        df = forward_differences(w1 * pa + w2 * ma, ref_index, h, others)
    elif form == "relative":
        df = relative_differences(pa, ref_index, h, others, w_s=w1, m=m, w_m=w2)
    else:
        raise ValueError(f"gradient form must be one of {GRADIENT_FORMS}, got {form!r}")
    return least_squares_gradient(U, df)
