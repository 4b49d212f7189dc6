"""Scenes: a sweet pepper (ellipsoid), planar leaf occluders, a stem and a background.

World frame = the robot's base frame (metres, z up). A scene is a plain dict so that it is
stored with its trial as JSON; ``make_scene`` builds one from the paper's Table I
parameters (target and occluder offsets in y, z, occluder angle theta) plus colour
variation drawn from a seeded generator.
"""

from __future__ import annotations

import colorsys
from typing import Any

import numpy as np

from mts_eval.model import leaf_frame

__all__ = ["NOMINAL", "OCCLUDER_LEAD", "leaf_frame", "make_scene"]

# Nominal target position: 0.35 m in front of the default robot's home camera pose.
NOMINAL = (0.90, 0.15, 0.90)
OCCLUDER_LEAD = 0.10  # leaf this far in front of the target centre (the authors: cx - 0.1)


def _rgb(h_deg: float, s: float, v: float) -> list[float]:
    return list(colorsys.hsv_to_rgb((h_deg % 360) / 360, s, v))


def make_scene(
    target_yz: tuple[float, float] = (0.0, 0.0),
    occluder_yz: tuple[float, float] | None = (0.0, 0.0),
    theta_deg: float = 0.0,
    seed: int = 0,
    image_noise: float = 2.0,
    leaf_axes: tuple[float, float] = (0.07, 0.035),
) -> dict[str, Any]:
    """One scene. ``theta_deg`` rotates the leaf in its plane (about the viewing axis)."""
    rng = np.random.default_rng(seed)
    x0, y0, z0 = NOMINAL
    centre = [x0, y0 + target_yz[0], z0 + target_yz[1]]
    radii = np.array([0.038, 0.040, 0.045]) * rng.uniform(0.92, 1.08, 3)
    target = {
        "centre": centre,
        "radii": radii.tolist(),
        "colour": _rgb(rng.uniform(-8, 6), rng.uniform(0.75, 0.95), rng.uniform(0.65, 0.9)),
    }
    stem = {
        "base": [centre[0], centre[1], centre[2] + radii[2] * 0.9],
        "radius": 0.006,
        "length": 0.09,
        "colour": _rgb(rng.uniform(85, 110), 0.6, 0.45),
    }
    occluders = []
    if occluder_yz is not None:
        occluders.append(
            {
                "centre": [x0 - OCCLUDER_LEAD, y0 + occluder_yz[0], z0 + occluder_yz[1]],
                "normal": [-1.0, 0.0, 0.0],
                "axes": list(leaf_axes),
                "theta_deg": theta_deg,
                "colour": _rgb(
                    rng.uniform(90, 125), rng.uniform(0.55, 0.8), rng.uniform(0.35, 0.6)
                ),
            }
        )
    background = {
        "x": x0 + 0.45,
        "colour": _rgb(rng.uniform(70, 110), 0.45, 0.3),
        "colour2": _rgb(rng.uniform(25, 45), 0.5, 0.35),
    }
    return {
        "target": target,
        "stem": stem,
        "occluders": occluders,
        "background": background,
        "light": [-0.6, -0.3, 0.75],
        "ambient": 0.35,
        "image_noise": image_noise,
        "seed": seed,
    }
