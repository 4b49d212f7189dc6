"""The paper's rotated-HSV Gaussian segmenter (section III-C, eq. 10), exact and fast.

Features: OpenCV's full-range 8-bit HSV (H, S, V in 0..255, 256 hue steps per turn), the
hue rotated by 90 degrees (+64 steps, mod 256) so red (about 315..45 degrees) becomes one
contiguous band. A pixel is target where the diagonal-covariance Gaussian log-likelihood

    log N(x | mu, diag(var)) = sum_c [-(x_c - mu_c)^2 / (2 var_c) - log(2 pi var_c) / 2]

exceeds ``log tau`` (eq. 10 thresholded at tau). The decision depends only on the pixel's
(R, G, B), so it is tabulated once for all 2^24 colours with exactly the float expression a
per-pixel implementation uses; at run time a pixel costs one table lookup. For a tau
sweep the table holds, per colour, how many of the K thresholds it passes, and one
histogram of that level gives p for all K thresholds at once.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from mts_eval.errors import MtsError
from mts_eval.fileio import atomic_write_text
from mts_eval.segment.base import Segmentation, check_rgb, from_mask, keep_largest
from mts_eval.segment.colour_table import (
    DecisionTable,
    LevelTable,
    decide,
    decide_many,
    lookup,
    shares_above,
    shares_above_many,
)
from mts_eval.segment.params import flag, number, whole

HUE_ROTATION_STEPS = 64  # 90 degrees in OpenCV's 256-step full-range hue


@dataclass(frozen=True)
class GaussianModel:
    """mu and var of the rotated-HSV features (H_rot, S, V), each in 0..255 units."""

    mu: tuple[float, float, float] = (64.0, 190.0, 150.0)
    var: tuple[float, float, float] = (64.0, 1600.0, 3600.0)
    n_pixels: int = 0

    def __post_init__(self) -> None:
        values = (*self.mu, *self.var)
        finite = all(isinstance(v, int | float) and math.isfinite(v) for v in values)
        if len(self.mu) != 3 or len(self.var) != 3 or not finite or min(self.var) <= 0:
            # a NaN mean made every likelihood NaN: no pixel a target, p = 0 everywhere
            raise MtsError(
                f"Gaussian model needs 3 finite means and 3 finite positive variances: {self}"
            )

    def channel_terms(self, c: int, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Channel c's additive term of the log-likelihood at feature values ``x``."""
        mu, var = self.mu[c], self.var[c]
        return -((x - mu) ** 2) / (2.0 * var) - 0.5 * math.log(2.0 * math.pi * var)

    def log_tau_at_mahalanobis(self, d: float) -> float:
        """The log-likelihood of a point at Mahalanobis distance d from mu."""
        return -0.5 * d * d - 0.5 * sum(math.log(2.0 * math.pi * v) for v in self.var)

    def save(self, path: Path, force: bool = False) -> None:
        """Write the model as a small TOML file."""
        text = (
            "# rotated-HSV Gaussian (mts-eval): OpenCV full-range HSV, hue rotated +90 deg\n"
            "[rotated_hsv_gaussian]\n"
            f"mu = [{', '.join(repr(float(m)) for m in self.mu)}]\n"
            f"var = [{', '.join(repr(float(v)) for v in self.var)}]\n"
            f"n_pixels = {self.n_pixels}\n"
        )
        atomic_write_text(path, text, force)

    @classmethod
    def load(cls, path: Path) -> GaussianModel:
        try:
            doc = tomllib.loads(Path(path).read_text())["rotated_hsv_gaussian"]
            return cls(tuple(doc["mu"]), tuple(doc["var"]), int(doc.get("n_pixels", 0)))
        except MtsError as err:
            raise MtsError(f"{path}: {err}") from None
        except (OSError, tomllib.TOMLDecodeError, KeyError, TypeError, ValueError) as err:
            raise MtsError(f"Gaussian model {path}: {type(err).__name__}: {err}") from None


def rotated_hsv(rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """HxWx3 uint8 features (H rotated by 90 degrees, S, V)."""
    hsv = np.asarray(cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV_FULL), np.uint8)
    hsv[..., 0] += np.uint8(HUE_ROTATION_STEPS)  # uint8 arithmetic wraps: mod 256
    return hsv


def log_likelihood(model: GaussianModel, features: NDArray[np.uint8]) -> NDArray[np.float64]:
    """Eq. 10 in log form, evaluated in float64 per element (the reference computation)."""
    x = features.astype(np.float64)
    return (
        model.channel_terms(0, x[..., 0])
        + model.channel_terms(1, x[..., 1])
        + model.channel_terms(2, x[..., 2])
    )


@lru_cache(maxsize=1)
def _all_colours_features() -> NDArray[np.uint8]:
    """Rotated-HSV features of every 24-bit colour, indexed by r | g << 8 | b << 16."""
    ramp = np.arange(256, dtype=np.uint8)
    rgb = np.empty((256, 256, 256, 3), np.uint8)  # [b, g, r]
    rgb[..., 0] = ramp[None, None, :]
    rgb[..., 1] = ramp[None, :, None]
    rgb[..., 2] = ramp[:, None, None]
    return rotated_hsv(rgb.reshape(4096, 4096, 3)).reshape(-1, 3)


@lru_cache(maxsize=8)
def colour_log_likelihood(model: GaussianModel) -> NDArray[np.float64]:
    """Log-likelihood of every 24-bit colour: the reference's float expression, each
    channel's term looked up by its feature value and the three added in its order."""
    terms = np.stack([model.channel_terms(c, np.arange(256, dtype=np.float64)) for c in range(3)])
    out = np.empty(1 << 24, np.float64)
    _sum_terms(_all_colours_features(), terms, out)
    return out


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _sum_terms(feats, terms, out):  # type: ignore[no-untyped-def]
    """``out[i] = terms[0, f0] + terms[1, f1] + terms[2, f2]`` (left to right, as numpy
    adds the three gathered arrays) for each row (f0, f1, f2) of ``feats``: one pass, 40
    against 410 ms for the 2^24 colours, without three 128 MB temporaries."""
    for i in range(out.size):
        out[i] = terms[0, feats[i, 0]] + terms[1, feats[i, 1]] + terms[2, feats[i, 2]]


@lru_cache(maxsize=8)
def decision_table(model: GaussianModel, log_tau: float) -> DecisionTable:
    """Which colours are target (log-likelihood > log_tau), as the two-level table the
    segmentation pass reads (see ``colour_table``)."""
    return DecisionTable.of(colour_log_likelihood(model) > log_tau)


def level_table(model: GaussianModel, log_taus: tuple[float, ...]) -> NDArray[np.uint8]:
    """Per colour, how many of the (ascending) thresholds its log-likelihood exceeds."""
    if len(log_taus) > 255 or list(log_taus) != sorted(log_taus):
        raise MtsError("a tau sweep takes at most 255 thresholds in ascending order")
    ll = colour_log_likelihood(model)
    return np.searchsorted(np.asarray(log_taus), ll, side="left").astype(np.uint8)


def counts_above(hist: NDArray[np.int64], k: int) -> NDArray[np.int64]:
    """For each threshold j < k, how many pixels have a level above j, from the
    256-bin histogram of their levels."""
    return np.asarray(hist[::-1].cumsum()[::-1][1 : k + 1], np.int64)


class RotatedHsvGaussian:
    """``rotated-hsv-gaussian``: threshold tau on eq. 10, optional morphology
    (``morph`` = opening kernel size in pixels, 0 = none) and largest-component filter."""

    name = "rotated-hsv-gaussian"

    def __init__(
        self,
        model: GaussianModel | None = None,
        tau: float | None = None,
        log_tau: float | None = None,
        morph: int = 0,
        largest: bool = False,
        spec: str = "rotated-hsv-gaussian",
    ) -> None:
        self.model = model or GaussianModel()
        # what the spec left to defaults, for the run to say (see ``assumed``)
        self._defaults = (model is None, tau is None and log_tau is None)
        if tau is not None and log_tau is not None:
            raise MtsError(f"{spec}: give tau or log_tau, not both")
        if tau is not None and number(spec, "tau", tau) <= 0:
            raise MtsError(f"{spec}: tau must be > 0, got {tau}")
        # default: accept colours within Mahalanobis distance 3 of mu
        self.log_tau = (
            math.log(tau)
            if tau is not None
            else number(spec, "log_tau", log_tau)
            if log_tau is not None
            else self.model.log_tau_at_mahalanobis(3.0)
        )
        self.morph, self.spec = whole(spec, "morph", morph, 0), spec
        self.largest = flag(spec, "largest", largest)
        self._table: DecisionTable | None = None

    def assumed(self, swept: bool = False) -> dict[str, str]:
        """The settings the spec left to defaults, named for a warning line: the built-in
        model (not fitted to the recordings) and, unless ``swept``, the threshold."""
        out = {}
        if self._defaults[0]:
            m = self.model
            out["segmenter model"] = (
                f"built-in (mu {', '.join(f'{v:g}' for v in m.mu)}; var "
                f"{', '.join(f'{v:g}' for v in m.var)}: not fitted to these images)"
            )
        if self._defaults[1] and not swept:
            out["segmenter log_tau"] = f"{self.log_tau:.4g} (Mahalanobis distance 3)"
        return out

    @property
    def table(self) -> DecisionTable:
        """The decision table of this model and threshold (built once, then kept)."""
        if self._table is None:
            self._table = decision_table(self.model, self.log_tau)
        return self._table

    def postprocess(self, mask8: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """Morphological opening and the largest-component filter, if enabled."""
        if self.morph > 1:
            kernel = np.ones((self.morph, self.morph), np.uint8)
            mask8 = np.asarray(cv2.morphologyEx(mask8, cv2.MORPH_OPEN, kernel), np.uint8)
        return keep_largest(mask8) if self.largest else mask8

    def segment(
        self, rgb: NDArray[np.uint8], labels: NDArray[np.uint8] | None = None
    ) -> Segmentation:
        mask8, count = decide(self.table, rgb, self.name)
        if self.morph > 1 or self.largest:
            return from_mask(self.postprocess(mask8))
        return Segmentation(mask8, count / mask8.size)

    def segment_many(self, images: Sequence[NDArray[np.uint8]], threads: int) -> list[Segmentation]:
        """``segment`` of each of a capture's images, on ``threads`` threads at once
        (``decide_many``): the same masks and p."""
        decided = decide_many(self.table, images, self.name, threads)
        if self.morph > 1 or self.largest:
            return [from_mask(self.postprocess(mask8)) for mask8, _ in decided]
        return [Segmentation(mask8, count / mask8.size) for mask8, count in decided]

    def sweep_many(
        self, images: Sequence[NDArray[np.uint8]], log_taus: ArrayLike, threads: int
    ) -> list[NDArray[np.float64]]:
        """``sweep`` of each of a capture's images, on ``threads`` threads at once
        (``shares_above_many``; with morphology or the largest-component filter, one
        image after another): the same p."""
        taus = np.asarray(log_taus, dtype=np.float64)
        if self.morph > 1 or self.largest:
            return [self.sweep(im, taus) for im in images]
        table = _cached_levels(self.model, taus.tobytes())
        return shares_above_many(table, images, taus.size, self.name, threads)

    def sweep(self, rgb: NDArray[np.uint8], log_taus: ArrayLike) -> NDArray[np.float64]:
        """p for every threshold in ``log_taus`` (ascending) from one lookup and one
        histogram. Exact for the raw mask; with morphology or the largest-component filter
        each threshold's mask is post-processed from the same level image."""
        taus = np.asarray(log_taus, dtype=np.float64)
        table = _cached_levels(self.model, taus.tobytes())
        if not (self.morph > 1 or self.largest):
            return shares_above(table, rgb, taus.size, self.name)
        levels = lookup(table, rgb, self.name)
        counts = [
            cv2.countNonZero(self.postprocess(np.where(levels > k, np.uint8(255), np.uint8(0))))
            for k in range(taus.size)
        ]
        return np.asarray(np.array(counts) / levels.size, np.float64)


@lru_cache(maxsize=4)
def _cached_levels(model: GaussianModel, log_taus: bytes) -> LevelTable:
    """The level table of thresholds given as float64 bytes (a cheap cache key)."""
    return LevelTable.of(level_table(model, tuple(np.frombuffer(log_taus, np.float64).tolist())))


def fit(images: list[NDArray[np.uint8]], masks: list[NDArray[np.bool_]]) -> GaussianModel:
    """Maximum-likelihood mu and var (diagonal) of the target pixels' rotated-HSV features."""
    feats = [rotated_hsv(check_rgb(im, "fit"))[m] for im, m in zip(images, masks, strict=True)]
    x = np.concatenate(feats).astype(np.float64) if feats else np.zeros((0, 3))
    if len(x) < 2:
        raise MtsError("fit: fewer than 2 labelled target pixels")
    var = np.maximum(x.var(axis=0), 1e-6)
    return GaussianModel(tuple(x.mean(axis=0).tolist()), tuple(var.tolist()), len(x))
