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

from mts_eval.segment.base import Segmentation, check_rgb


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
        self.lower1 = np.array([h_lo, s_lo, v_lo], np.uint8)
        self.upper1 = np.array([h_hi, s_hi, v_hi], np.uint8)
        self.lower2 = np.array([180 - h_hi, s_lo, v_lo], np.uint8)
        self.upper2 = np.array([180, s_hi, v_hi], np.uint8)
        self.min_area, self.blur, self.spec = float(min_area), int(blur), spec
        self.kernel = np.ones((int(kernel), int(kernel)), np.uint8)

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
