"""``ground-truth``: the recorded label images (the simulator writes them), so that
segmentation error can be told apart from method error."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from mts_eval.errors import MtsError
from mts_eval.model import LABEL_TARGET
from mts_eval.segment.base import Segmentation, from_mask


class GroundTruthSegmenter:
    """Target = pixels labelled LABEL_TARGET; p = their share of the image."""

    name = "ground-truth"

    def __init__(self, spec: str = "ground-truth") -> None:
        self.spec = spec

    def segment(
        self, rgb: NDArray[np.uint8], labels: NDArray[np.uint8] | None = None
    ) -> Segmentation:
        if labels is None:
            raise MtsError("ground-truth segmenter: this image has no ground-truth labels")
        return from_mask(np.where(labels == LABEL_TARGET, np.uint8(255), np.uint8(0)))
