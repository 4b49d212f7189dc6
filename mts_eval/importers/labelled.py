"""Images with ground-truth labels from trials (what the simulator records)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from mts_eval.errors import MtsError
from mts_eval.images import contiguous_rgb
from mts_eval.importers import TrialInput, open_input, rig_assumed
from mts_eval.layout.rig import RigProfile

Pair = tuple[NDArray[np.uint8], NDArray[np.uint8]]


@dataclass
class LabelledCount:
    """What ``labelled_images`` read: the (rgb, labels) ``images`` it gave, from how many
    ``trials``; the camera images it left out for want of a label image (``unlabelled``);
    the trials that could not be read (``failed``: path and error), whose images are not
    used; and what was assumed in reading them (``assumed``: what -> how many trials)."""

    images: int = 0
    trials: int = 0
    unlabelled: int = 0
    failed: list[tuple[Path, MtsError]] = field(default_factory=list)
    assumed: Counter[str] = field(default_factory=Counter)


def labelled_images(
    inputs: list[TrialInput], rig: RigProfile | None, count: LabelledCount | None = None
) -> Iterator[Pair]:
    """(rgb, labels) for every camera image of every step that has ground-truth labels;
    each trial read with ``rig``, or None: with its manifest's rig (``input_rig``). A
    trial that fails to read is noted in ``count`` and left out whole (none of its
    images is given); with none given at all, MtsError."""
    count = LabelledCount() if count is None else count
    for inp in inputs:
        try:
            pairs, unlabelled = _trial_pairs(inp, rig)
        except MtsError as err:
            count.failed.append((inp.path, err))
            continue
        count.trials += bool(pairs)
        count.assumed.update(f"{k} {v}" for k, v in rig_assumed(inp, rig).items())
        count.images += len(pairs)
        count.unlabelled += unlabelled
        yield from pairs
    if not count.images:
        raise MtsError(f"no ground-truth label images in the given trials{_failed(count)}")


def _failed(count: LabelledCount) -> str:
    """The trials that failed, for the error that no image was read: how many, the first."""
    if not count.failed:
        return ""
    path, err = count.failed[0]
    first = str(err) if str(path) in str(err) else f"{path}: {err}"
    return f" ({len(count.failed)} could not be read; the first: {first})"


def _trial_pairs(inp: TrialInput, rig: RigProfile | None) -> tuple[list[Pair], int]:
    """One trial's labelled images, and how many of its camera images have no label."""
    pairs, unlabelled = [], 0
    src = open_input(inp, rig)
    try:
        for step in src.steps():
            labels = step.ground_truth.labels if step.ground_truth else {}
            for im in step.images:
                lab = labels.get(im.index)
                if lab is None:
                    unlabelled += 1
                    continue
                if lab.shape != im.rgb.shape[:2]:
                    raise MtsError(
                        f"{inp.path}: step {step.index} camera {im.index}: label image "
                        f"{lab.shape[1]}x{lab.shape[0]} is not the size of its image "
                        f"{im.rgb.shape[1]}x{im.rgb.shape[0]}"
                    )
                pairs.append((contiguous_rgb(im.rgb), np.ascontiguousarray(lab)))
    finally:
        src.close()
    return pairs, unlabelled
