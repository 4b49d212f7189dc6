"""Image / mask pairs from two folders, matched by file name without its suffix."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from mts_eval.errors import MtsError
from mts_eval.model import LABEL_TARGET

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
LOSSLESS = (".png", ".bmp", ".tif", ".tiff")  # what a mask may be: JPEG's edges are noise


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


def _by_name(folder: Path, what: str) -> dict[str, Path]:
    """The image files of ``folder`` by name without suffix; two of one name are an error."""
    found: dict[str, Path] = {}
    for f in sorted(Path(folder).iterdir()):
        if f.suffix.lower() not in IMAGE_SUFFIXES:
            continue
        if f.stem in found:
            raise MtsError(f"{folder}: two {what}s named {f.stem}: {found[f.stem].name}, {f.name}")
        found[f.stem] = f
    return found


def image_mask_pairs(
    images: Path, masks: Path
) -> Iterator[tuple[NDArray[np.uint8], NDArray[np.uint8]]]:
    """(rgb, labels) for every image in ``images`` (PNG, JPEG, BMP or TIFF), its mask the
    file of the same name in ``masks`` (PNG, BMP or TIFF: a JPEG mask is refused, as its
    compression makes the target's edges noise that reads as target)."""
    files, mask_files = _by_name(images, "image"), _by_name(masks, "mask")
    if not files:
        raise MtsError(f"{images}: no images ({', '.join(IMAGE_SUFFIXES)})")
    for name, f in files.items():
        m = mask_files.get(name)
        if m is None:
            raise MtsError(f"{f}: no mask {Path(masks) / name}.png")
        if m.suffix.lower() not in LOSSLESS:
            raise MtsError(
                f"{m}: a {m.suffix} mask is lossy: its compression turns the target's edges "
                "into noise that reads as target; give PNG, BMP or TIFF"
            )
        rgb, lab = read_rgb(f), read_labels(m)
        if lab.shape != rgb.shape[:2]:
            raise MtsError(f"{m}: mask size {lab.shape} differs from image {rgb.shape[:2]}")
        yield rgb, lab
