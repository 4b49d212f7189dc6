"""Images with ground-truth labels from trials (what the simulator records)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from numpy.typing import NDArray

from mts_eval.errors import MtsError
from mts_eval.images import contiguous_rgb
from mts_eval.importers import TrialInput, open_input
from mts_eval.layout.rig import RigProfile


def labelled_images(
    inputs: list[TrialInput], rig: RigProfile | None
) -> Iterator[tuple[NDArray[np.uint8], NDArray[np.uint8]]]:
    """(rgb, labels) for every camera image of every step that has ground-truth labels;
    each trial read with ``rig``, or None: with its manifest's rig (``input_rig``)."""
    found = 0
    for inp in inputs:
        src = open_input(inp, rig)
        try:
            for step in src.steps():
                if step.ground_truth is None:
                    continue
                for im in step.images:
                    lab = step.ground_truth.labels.get(im.index)
                    if lab is not None:
                        found += 1
                        yield contiguous_rgb(im.rgb), np.ascontiguousarray(lab)
        finally:
            src.close()
    if not found:
        raise MtsError("no ground-truth label images in the given trials")
