"""Kinematics figures: time per m(q) and per IK of all camera offsets."""

from __future__ import annotations

from mts_eval.bench.common import Figures, best_of, figure
from mts_eval.geometry import harvey_2019
from mts_eval.kinematics import HOME_Q, default_robot


def run() -> Figures:
    robot, offsets = default_robot(), harvey_2019().offsets
    manip = best_of(lambda: robot.manipulability(HOME_Q), 5, 2000)
    ik9 = best_of(lambda: robot.camera_configurations(HOME_Q, offsets), 5, 50)
    return {
        "kin_manip_us": figure(manip * 1e6, "us", "<= 20"),
        "kin_ik9_ms": figure(ik9 * 1e3, "ms", "<= 5"),
    }
