"""Segmentation figures: the fast Gaussian path, its speed-up over float, tau sweeps."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable

import cv2
import numpy as np

from mts_eval.bench.common import Figures, best_of, figure, interleaved_best
from mts_eval.segment.gaussian import GaussianModel, RotatedHsvGaussian, log_likelihood, rotated_hsv


def _scene(w: int, h: int, seed: int = 0) -> np.ndarray:
    """A noisy green image with a red ellipse: realistic colour statistics for the tables."""
    rng = np.random.default_rng(seed)
    img = np.empty((h, w, 3), np.float64)
    img[:] = (40, 110, 35)
    mask = np.zeros((h, w), np.uint8)
    cv2.ellipse(mask, (w // 2, h // 2), (w // 5, h // 4), 20, 0, 360, 1, -1)
    img[mask > 0] = (190, 25, 30)
    img += rng.normal(0, 15, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def _sim_view() -> np.ndarray:
    """The simulator's centre view of a pepper behind a leaf (brown ground, whose colours
    lie near the red target's: most of its pixels pass a hull of differences alone)."""
    from mts_eval.bench.imports import bench_trial

    return bench_trial(1).steps[0].images[4].rgb


# another process reading at random through 64 MB: a neighbour that crowds the shared cache
CROWD = """
import numpy as np
a = np.ones(8 << 20)
i = np.random.default_rng(0).integers(0, a.size, 1 << 22)
while True:
    a[i] += 1.0
"""


def crowded(fn: Callable[[], object], number: int) -> float:
    """Best mean seconds per call of ``fn`` while ``CROWD`` runs in another process (on
    the other core of a 2-core machine): what the speed is where the cache is shared."""
    crowd = subprocess.Popen([sys.executable, "-c", CROWD])
    try:
        time.sleep(0.5)  # its array allocated and in use
        return min(best_of(fn, 1, number) for _ in range(7))
    finally:
        crowd.kill()
        crowd.wait()


def run() -> Figures:
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # one core, as the goals are stated
    try:
        model = GaussianModel()
        seg = RotatedHsvGaussian(model)
        seg.segment(_scene(8, 8))  # build the colour table outside the timing
        img224, img640, sim224 = _scene(224, 224), _scene(640, 480), _sim_view()
        taus = np.linspace(model.log_tau_at_mahalanobis(6), model.log_tau_at_mahalanobis(0.5), 64)
        seg.sweep(img224, taus)  # build the level table outside the timing
        t = interleaved_best(
            {
                "fast224": (lambda: seg.segment(img224), 300),
                "ref224": (lambda: log_likelihood(model, rotated_hsv(img224)) > seg.log_tau, 30),
                "sweep224": (lambda: seg.sweep(img224, taus), 300),
                "fast640": (lambda: seg.segment(img640), 50),
                "sim224": (lambda: seg.segment(sim224), 300),
                "simref224": (lambda: log_likelihood(model, rotated_hsv(sim224)) > seg.log_tau, 30),
            },
            7,
        )
        t_crowded = crowded(lambda: seg.segment(img224), 300)
    finally:
        cv2.setNumThreads(threads)
    return {
        "seg_fast_fps_224": figure(1 / t["fast224"], "frames/s", ">= 3000"),
        "seg_fast_speedup_224": figure(t["ref224"] / t["fast224"], "x", ">= 15"),
        "seg_fast_speedup_224_sim": figure(t["simref224"] / t["sim224"], "x", "none set"),
        "seg_fast_fps_640": figure(1 / t["fast640"], "frames/s", "none set"),
        "tau_sweep64_cost_ratio": figure(t["sweep224"] / t["fast224"], "x", "<= 1.5"),
        "seg_table_kib": figure(seg.table.nbytes / 1024, "KiB", "a few hundred (in cache)"),
        "seg_fast_fps_224_crowded": figure(1 / t_crowded, "frames/s", "none set (with CROWD)"),
        "seg_crowded_cost": figure(t_crowded / t["fast224"], "x", "none set (crowded / alone)"),
    }
