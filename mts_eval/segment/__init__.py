"""Segmenters: an RGB image in; a mask, p, centroid and blob statistics out.

A registry maps a name to a class; ``get_segmenter("rotated-hsv-gaussian:tau=1e-6")``
builds one. Third-party segmenters register through the entry-point group
``mts_eval.segmenters`` (``name = "package.module:Class"``); the class is called with the
spec's parameters as keyword strings converted like the built-ins' (numbers, booleans).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mts_eval.errors import MtsError
from mts_eval.registry import find_class, parse_spec, plugin_names
from mts_eval.segment.base import Blob, Segmentation, Segmenter, SupportsSweep, segment_batch
from mts_eval.segment.gaussian import GaussianModel, RotatedHsvGaussian, fit
from mts_eval.segment.ground_truth import GroundTruthSegmenter
from mts_eval.segment.hsv_threshold import HsvThreshold

SEGMENTERS: dict[str, type] = {
    "rotated-hsv-gaussian": RotatedHsvGaussian,
    "hsv-threshold": HsvThreshold,
    "ground-truth": GroundTruthSegmenter,
}
ENTRY_POINT_GROUP = "mts_eval.segmenters"

__all__ = [
    "SEGMENTERS",
    "Blob",
    "GaussianModel",
    "Segmentation",
    "Segmenter",
    "SupportsSweep",
    "fit",
    "get_segmenter",
    "require_sweep",
    "segment_batch",
    "segmenter_names",
    "threshold_once",
]


def _value(text: str) -> Any:
    low = text.lower()
    if low in ("true", "yes", "on"):
        return True
    if low in ("false", "no", "off"):
        return False
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def segmenter_names() -> list[str]:
    """Built-in names, then installed plugins."""
    return plugin_names(SEGMENTERS, ENTRY_POINT_GROUP)


def threshold_once(seg_specs: list[str], swept: bool) -> None:
    """Refuse a segmenter spec that sets its threshold (tau or log_tau) where thresholds
    are swept (a sweep, a tune, segment eval): the swept ones replaced the spec's, unsaid.
    ``logged`` (no segmenter) sets none."""
    for spec in seg_specs if swept else []:
        if spec != "logged" and {"tau", "log_tau"} & set(parse_spec(spec)[1]):
            raise MtsError(
                f"segmenter {spec!r} sets a threshold and the thresholds are swept too: "
                "give it once (drop tau, log_tau from the spec)"
            )


def require_sweep(seg_specs: list[str], what: str) -> None:
    """Refuse, before any trial is read, a segmenter without a threshold sweep
    (SupportsSweep) where ``what`` (a tau grid, a tau space) sweeps thresholds; ``logged``
    (no segmenter) has none."""
    for spec in seg_specs:
        if spec == "logged" or not isinstance(get_segmenter(spec), SupportsSweep):
            raise MtsError(f"{what} needs a segmenter with a sweep, not {spec!r}")


def get_segmenter(spec: str) -> Segmenter:
    """Build a segmenter from ``name:key=value,...``. For ``rotated-hsv-gaussian`` the
    parameter ``model`` names a TOML model file written by ``segment fit``."""
    name, raw = parse_spec(spec)
    params = {k: _value(v) for k, v in raw.items()}
    cls = find_class("segmenter", name, SEGMENTERS, ENTRY_POINT_GROUP)
    if name == "rotated-hsv-gaussian" and "model" in params:
        params["model"] = GaussianModel.load(Path(str(raw["model"])))
    try:
        seg = cls(spec=spec, **params)
    except TypeError as err:
        raise MtsError(f"segmenter {spec!r}: {err}") from None
    if not isinstance(seg, Segmenter):
        raise MtsError(f"segmenter {name!r} does not implement the Segmenter protocol")
    return seg
