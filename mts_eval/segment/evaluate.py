"""Segmentation against ground truth over a tau grid: IoU, precision, recall, p error.

For the rotated-HSV Gaussian without post-processing, the per-pixel level (how many of the
K thresholds a colour passes) is looked up once per image; two histograms of it (over
target and non-target pixels) give true and false positives for all K thresholds.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from mts_eval.model import LABEL_TARGET
from mts_eval.segment.colour_table import lookup
from mts_eval.segment.gaussian import (
    RotatedHsvGaussian,
    _cached_levels,
    counts_above,
)


def evaluate_tau_grid(
    segmenter: RotatedHsvGaussian,
    log_taus: NDArray[np.float64],
    pairs: Iterable[tuple[NDArray[np.uint8], NDArray[np.uint8]]],
) -> pd.DataFrame:
    """One row per threshold: tau, log_tau, iou, precision, recall, mean and worst |p error|.

    ``pairs`` yields (rgb, label image); target = LABEL_TARGET. Pixel counts are summed
    over all images (micro-averaged); p errors are per image.
    """
    taus = np.sort(np.asarray(log_taus, dtype=np.float64))
    k = len(taus)
    tp, fp, fn = np.zeros(k), np.zeros(k), np.zeros(k)
    p_err: list[NDArray[np.float64]] = []
    table = _cached_levels(segmenter.model, taus.tobytes())
    post = segmenter.morph > 1 or segmenter.largest
    for rgb, labels in pairs:
        levels = lookup(table, rgb, segmenter.name)
        gt = labels == LABEL_TARGET
        if post:
            masks = [
                segmenter.postprocess(np.where(levels > j, np.uint8(255), np.uint8(0))) > 0
                for j in range(k)
            ]
            tp_i = np.array([np.count_nonzero(m & gt) for m in masks], float)
            pos_i = np.array([np.count_nonzero(m) for m in masks], float)
        else:
            tp_i = counts_above(np.bincount(levels[gt], minlength=256), k).astype(float)
            pos_i = counts_above(np.bincount(levels.ravel(), minlength=256), k).astype(float)
        n_gt = float(np.count_nonzero(gt))
        tp += tp_i
        fp += pos_i - tp_i
        fn += n_gt - tp_i
        p_err.append(np.abs(pos_i - n_gt) / gt.size)
    errs = np.array(p_err) if p_err else np.zeros((0, k))
    with np.errstate(invalid="ignore", divide="ignore"):
        return pd.DataFrame(
            {
                "tau": np.exp(taus),
                "log_tau": taus,
                "iou": tp / (tp + fp + fn),
                "precision": tp / (tp + fp),
                "recall": tp / (tp + fn),
                "p_error_mean": errs.mean(axis=0) if len(errs) else np.nan,
                "p_error_max": errs.max(axis=0) if len(errs) else np.nan,
            }
        )
