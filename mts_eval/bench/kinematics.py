"""Kinematics figures: time per m(q) and per IK of all camera offsets."""

from __future__ import annotations

import time

from mts_eval.bench.common import Figures, figure
from mts_eval.geometry import harvey_2019
from mts_eval.kinematics import HOME_Q, default_robot


def _best_of(fn, repeats: int, number: int) -> float:
    """Best mean seconds per call over ``repeats`` runs of ``number`` calls."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best


def run() -> Figures:
    robot, offsets = default_robot(), harvey_2019().offsets
    manip = _best_of(lambda: robot.manipulability(HOME_Q), 5, 2000)
    ik9 = _best_of(lambda: robot.camera_configurations(HOME_Q, offsets), 5, 50)
    return {
        "kin_manip_us": figure(manip * 1e6, "us", "<= 20"),
        "kin_ik9_ms": figure(ik9 * 1e3, "ms", "<= 5"),
    }
