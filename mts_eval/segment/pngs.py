"""Image / mask pairs from folders of PNG files matched by file name."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from mts_eval.errors import MtsError
from mts_eval.model import LABEL_TARGET


def read_rgb(path: Path) -> NDArray[np.uint8]:
    """An 8-bit colour image file as RGB."""
    bgr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if bgr is None:
        raise MtsError(f"{path}: not a readable image")
    if bgr.dtype != np.uint8 or bgr.ndim != 3 or bgr.shape[2] not in (3, 4):
        raise MtsError(f"{path}: need an 8-bit colour image, got {bgr.dtype} {bgr.shape}")
    code = cv2.COLOR_BGRA2RGB if bgr.shape[2] == 4 else cv2.COLOR_BGR2RGB
    return np.asarray(cv2.cvtColor(bgr, code), np.uint8)


def read_labels(path: Path) -> NDArray[np.uint8]:
    """A mask file as a label image: pixels non-zero in any colour channel become
    LABEL_TARGET, in the file's own bit depth (read as 8-bit grey, a 16-bit label mask of
    0 and 1 was all background)."""
    mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if mask is None:
        raise MtsError(f"{path}: not a readable mask image")
    lit = mask[..., :3].any(axis=2) if mask.ndim == 3 else mask > 0
    return np.where(lit, np.uint8(LABEL_TARGET), np.uint8(0))


def image_mask_pairs(
    images: Path, masks: Path
) -> Iterator[tuple[NDArray[np.uint8], NDArray[np.uint8]]]:
    """(rgb, labels) for every PNG in ``images`` that has a same-named PNG in ``masks``."""
    files = sorted(Path(images).glob("*.png"))
    if not files:
        raise MtsError(f"{images}: no .png images")
    for f in files:
        m = Path(masks) / f.name
        if not m.exists():
            raise MtsError(f"{f}: no mask {m}")
        rgb, lab = read_rgb(f), read_labels(m)
        if lab.shape != rgb.shape[:2]:
            raise MtsError(f"{m}: mask size {lab.shape} differs from image {rgb.shape[:2]}")
        yield rgb, lab
