"""Single-view estimators: one reference-camera image in; the direction of grad f (a unit
3-vector in the array frame) and, where the estimator gives them, the pitch and roll
corrections out. They stand in for the 3x3 array (Deep-3DMTS, the paper's closing
question): replay scores them against the array's and the true gradient, and the
simulator closes the loop with them (``--method single-view``).

Built-ins: ``mask-moments:model=FILE`` (fitted by ``mts-eval estimator fit``) and
``onnx:model=FILE`` (a network exported to ONNX; the ``onnx`` extra). Third-party
estimators register through the entry-point group ``mts_eval.estimators``
(``name = "package.module:Class"``); the class is called with ``spec=`` and the spec's
parameters as strings.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from mts_eval.errors import MtsError
from mts_eval.registry import find_class, parse_spec, plugin_names

ENTRY_POINT_GROUP = "mts_eval.estimators"


@dataclass(frozen=True)
class Estimate:
    """A single view's estimate: the unit direction of grad f in the array frame (zeros
    when the estimator sees no direction), and the pitch and roll corrections [rad] when
    it predicts them."""

    direction: NDArray[np.float64]
    pitch: float | None = None
    roll: float | None = None


@runtime_checkable
class Estimator(Protocol):
    """What an estimator implements: ``estimate(rgb)`` of an HxWx3 uint8 RGB image."""

    spec: str

    def estimate(self, rgb: NDArray[np.uint8]) -> Estimate: ...


def unit(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """``v`` scaled to length 1; zeros (no direction) for zeros and for a vector with any
    component NaN or infinite (NaN as 0 made [NaN, a, b] the direction of [0, a, b]).

    >>> unit(np.array([np.nan, 1.0, 0.0])).tolist()
    [0.0, 0.0, 0.0]
    """
    v = np.asarray(v, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(v))
    return v / n if np.isfinite(n) and n > 0 else np.zeros(3)


def _builtins() -> dict[str, Any]:
    from mts_eval.estimators.moments import MaskMoments
    from mts_eval.estimators.onnx import OnnxEstimator

    return {"mask-moments": MaskMoments, "onnx": OnnxEstimator}


def estimator_names() -> list[str]:
    """Built-in names, then installed plugins."""
    return plugin_names(_builtins(), ENTRY_POINT_GROUP)


def get_estimator(spec: str) -> Estimator:
    """Build an estimator from ``name:key=value,...``."""
    name, params = parse_spec(spec)
    cls = find_class("estimator", name, _builtins(), ENTRY_POINT_GROUP)
    try:
        est = cls(spec=spec, **params)
    except TypeError as err:
        raise MtsError(f"estimator {spec!r}: {err}") from None
    if not isinstance(est, Estimator):
        raise MtsError(f"estimator {name!r} does not implement the Estimator protocol")
    return est
