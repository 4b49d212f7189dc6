"""Small synthetic test images: a red ellipse (target) on a noisy green background."""

import cv2
import numpy as np

from mts_eval.model import LABEL_TARGET


def pepper_image(seed: int, size=(224, 224), noise=12.0, red=(190.0, 25.0, 30.0)):
    """(rgb, labels): an ellipse of colour ``red`` (scaled by a random brightness) at a
    random place on a green background, with Gaussian noise."""
    rng = np.random.default_rng(seed)
    h, w = size[1], size[0]
    labels = np.zeros((h, w), np.uint8)
    centre = (int(rng.integers(w // 4, 3 * w // 4)), int(rng.integers(h // 4, 3 * h // 4)))
    axes = (int(rng.integers(w // 10, w // 4)), int(rng.integers(h // 10, h // 4)))
    cv2.ellipse(labels, centre, axes, float(rng.uniform(0, 180)), 0, 360, LABEL_TARGET, -1)
    rgb = np.empty((h, w, 3), np.float64)
    rgb[:] = (40, 110, 35)
    rgb[labels == LABEL_TARGET] = np.array(red) * rng.uniform(0.7, 1.1)
    rgb += rng.normal(0, noise, rgb.shape)
    return np.clip(rgb, 0, 255).astype(np.uint8), labels
