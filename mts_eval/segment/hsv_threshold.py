"""``hsv-threshold``: the authors' OpenCV pipeline (their ROS ``detect_objects``).

HSV (H in 0..180) of the image, 5x5 Gaussian blur of the HSV image, two-band ``inRange``
around red ([h_lo, s_lo, v_lo]-[h_hi, s_hi, v_hi] or [180-h_hi, s_lo, v_lo]-[180, s_hi, v_hi];
the authors' upper S and V are 255, and ``s_hi``/``v_hi`` cap both bands),
erode then dilate with a 5x5 kernel, the largest external contour kept if its area exceeds
``min_area``; p = contour area / image area, centroid from the contour's moments.
Blurring the HSV image averages hues across the wrap at 0/180: a red whose hues lie on
both sides of 0 falls in neither band and is lost, as it was in the authors' code.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from mts_eval.errors import MtsError
from mts_eval.segment.base import Segmentation, check_rgb
from mts_eval.segment.params import number, whole


class HsvThreshold:
    """The 2019 defaults: H 0-12, S 120-255, V 50-255, min area 500 px."""

    name = "hsv-threshold"

    def __init__(
        self,
        h_lo: int = 0,
        h_hi: int = 12,
        s_lo: int = 120,
        s_hi: int = 255,
        v_lo: int = 50,
        v_hi: int = 255,
        min_area: float = 500.0,
        blur: int = 5,
        kernel: int = 5,
        spec: str = "hsv-threshold",
    ) -> None:
        (h0, h1), (s0, s1) = _range(spec, "h", h_lo, h_hi, 180), _range(spec, "s", s_lo, s_hi)
        v0, v1 = _range(spec, "v", v_lo, v_hi)
        self.lower1 = np.array([h0, s0, v0], np.uint8)
        self.upper1 = np.array([h1, s1, v1], np.uint8)
        self.lower2 = np.array([180 - h1, s0, v0], np.uint8)
        self.upper2 = np.array([180, s1, v1], np.uint8)
        self.min_area, self.spec = number(spec, "min_area", min_area, 0.0), spec
        self.blur = whole(spec, "blur", blur, 1)
        if self.blur % 2 == 0:  # OpenCV's Gaussian kernel has a centre pixel
            raise MtsError(f"{spec}: blur must be odd, got {blur!r}")
        size = whole(spec, "kernel", kernel, 1)
        self.kernel = np.ones((size, size), np.uint8)

    def segment(
        self, rgb: NDArray[np.uint8], labels: NDArray[np.uint8] | None = None
    ) -> Segmentation:
        rgb = check_rgb(rgb, self.name)
        hsv = cv2.GaussianBlur(cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV), (self.blur, self.blur), 0)
        mask = cv2.bitwise_or(
            cv2.inRange(hsv, self.lower1, self.upper1), cv2.inRange(hsv, self.lower2, self.upper2)
        )
        mask = cv2.dilate(cv2.erode(mask, self.kernel), self.kernel)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        out = np.zeros(mask.shape, np.uint8)
        if contours:
            cnt = max(contours, key=cv2.contourArea)
            area = cv2.contourArea(cnt)
            if area > self.min_area:
                mom = cv2.moments(cnt)
                cv2.drawContours(out, [cnt], 0, 255, thickness=cv2.FILLED)
                centroid = (mom["m10"] / mom["m00"], mom["m01"] / mom["m00"])
                return Segmentation(out, area / mask.size, centroid)
        return Segmentation(out, 0.0, None)


def _range(spec: str, channel: str, lo: object, hi: object, top: int = 255) -> tuple[int, int]:
    """A channel's bounds, whole numbers from 0 to ``top`` (H: 180), the lower not above
    the upper (where it is, no colour passes and every image scores p = 0)."""
    a, b = whole(spec, f"{channel}_lo", lo, 0, top), whole(spec, f"{channel}_hi", hi, 0, top)
    if a > b:
        raise MtsError(f"{spec}: {channel}_lo {a} is above {channel}_hi {b}")
    return a, b
