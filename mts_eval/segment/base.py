"""The Segmenter protocol and what every segmenter returns."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import cv2
import numba
import numpy as np
from numpy.typing import NDArray

from mts_eval.errors import MtsError
from mts_eval.images import contiguous_rgb


@dataclass(frozen=True)
class Blob:
    """The largest connected target region: area (pixels), bounding box, and how many
    separate regions the mask had."""

    area: int
    bbox: tuple[int, int, int, int]  # x, y, width, height
    n_components: int


Centroid = tuple[float, float] | None
FROM_MASK: Any = object()  # Segmentation's default: the centroid of the mask, when asked


class Segmentation:
    """One image's result: ``mask8`` (uint8 HxW, 255 = target), ``p`` = target share of
    the image area, ``centroid`` (x, y) in pixels or None when nothing was found. Unless
    given, the centroid is the mask's mean pixel position, computed when first read."""

    def __init__(self, mask8: NDArray[np.uint8], p: float, centroid: Any = FROM_MASK) -> None:
        self.mask8, self.p, self._centroid = mask8, p, centroid

    @property
    def centroid(self) -> Centroid:
        if self._centroid is FROM_MASK:
            self._centroid = mask_centroid(self.mask8)
        c: Centroid = self._centroid
        return c

    @property
    def mask(self) -> NDArray[np.bool_]:
        """The target mask as booleans."""
        return self.mask8 > 0

    def largest_blob(self) -> Blob | None:
        """Statistics of the largest 8-connected component (None on an empty mask)."""
        n, _, stats, _ = cv2.connectedComponentsWithStats(self.mask8, connectivity=8)
        if n <= 1:
            return None
        k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        x, y, w, h, area = (int(v) for v in stats[k])
        return Blob(area, (x, y, w, h), n - 1)


@runtime_checkable
class Segmenter(Protocol):
    """Anything that turns an RGB image (and, if it needs them, ground-truth labels) into
    a Segmentation. ``name`` is the registry name, ``spec`` the full spec it was made from."""

    name: str
    spec: str

    def segment(
        self, rgb: NDArray[np.uint8], labels: NDArray[np.uint8] | None = None
    ) -> Segmentation: ...


@runtime_checkable
class SupportsSweep(Protocol):
    """A segmenter with a fast threshold sweep: p of one image for every log threshold
    of an ascending list at once (replay, sweep and tune then segment each image once
    for a whole tau grid)."""

    def sweep(self, rgb: NDArray[np.uint8], log_taus: Any) -> NDArray[np.float64]: ...


def require_rgb(rgb: NDArray[np.generic], who: str) -> None:
    """Refuse anything but a non-empty RGB uint8 HxWx3 image, with one clear line."""
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        kind = "mono" if rgb.ndim == 2 else f"{rgb.ndim}-D"
        raise MtsError(f"{who} needs an RGB uint8 HxWx3 image, got {kind} {rgb.dtype} {rgb.shape}")
    if rgb.size == 0:
        raise MtsError(f"{who}: the image is empty ({rgb.shape[1]}x{rgb.shape[0]} pixels)")


def require_shares(
    p: NDArray[np.float64], segmenter: Any, where: str, cameras: Sequence[int] = ()
) -> None:
    """``segmenter``'s p (a row per camera of ``cameras``) are shares of the image, eq. 1's
    p in [0, 1]: a NaN, a percentage or a pixel count (a plugin's) would be scored as
    one, so it is an error line naming the segmenter, ``where``, the camera and the value."""
    bad = np.flatnonzero(~((p >= 0) & (p <= 1)))
    if bad.size:
        who = getattr(segmenter, "name", type(segmenter).__name__)
        row = int(bad[0]) // max(p.size // max(len(cameras), 1), 1)
        cam = f", camera {cameras[row]}" if cameras else ""
        raise MtsError(
            f"{where}{cam}: segmenter {who} gave p = {float(p.flat[bad[0]])!r}: not a share "
            "of the image in [0, 1]"
        )


def check_rgb(rgb: NDArray[np.generic], who: str) -> NDArray[np.uint8]:
    """``require_rgb``, then the image as a contiguous array (one OpenCV pass for a view)."""
    require_rgb(rgb, who)
    return contiguous_rgb(rgb)  # type: ignore[arg-type]


def from_mask(mask8: NDArray[np.uint8]) -> Segmentation:
    """Segmentation of a 0/255 uint8 mask: p = pixel share, centroid from the mask."""
    return Segmentation(mask8, cv2.countNonZero(mask8) / mask8.size)


def mask_centroid(mask8: NDArray[np.uint8]) -> Centroid:
    """Mean pixel position of a mask's non-zero pixels (the binary image moments m10/m00,
    m01/m00, from exact integer sums, one rounding each); None when empty. A mask that is
    a flipped view (a rotated camera's) is summed as its buffer lies, and its moments
    flipped in integers. Any non-zero value is target, as in ``Segmentation.mask`` (the
    moments of the values gave a 0/1 mask's centroid 1/255 of its place)."""
    rows_back, cols_back = mask8.strides[0] < 0, mask8.strides[1] < 0
    base = mask8[:: -1 if rows_back else 1, :: -1 if cols_back else 1]
    if base.shape[1] > WIDEST:
        ys, xs = np.nonzero(base)
        n, sx, sy = xs.size, int(xs.sum()), int(ys.sum())
    else:
        n, sx, sy = (int(v) for v in _moments(np.ascontiguousarray(base)))
    if not n:
        return None
    h, w = base.shape
    sx = (w - 1) * n - sx if cols_back else sx  # column j of the view is w-1-j here
    sy = (h - 1) * n - sy if rows_back else sy
    return sx / n, sy / n


WIDEST = 92_681  # the widest row whose column numbers sum below 2^32 (``_moments``)


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _moments(mask):  # type: ignore[no-untyped-def]
    """The count of a 2-D array's non-zero elements and the sums of their column and row
    numbers, in one pass: per row in uint32 (exact up to WIDEST columns), which the
    compiler vectorises 8 wide: 11 us per 224 x 224, where three OpenCV passes took 20-35."""
    n = sx = sy = 0
    for y in range(mask.shape[0]):
        row, count, xs = mask[y], np.uint32(0), np.uint32(0)
        for x in range(mask.shape[1]):
            hit = np.uint32(row[x] != 0)
            count = np.uint32(count + hit)
            xs = np.uint32(xs + hit * np.uint32(x))
        n, sx, sy = n + int(count), sx + int(xs), sy + int(count) * y
    return n, sx, sy


@runtime_checkable
class SupportsMany(Protocol):
    """A segmenter that segments a capture's images on several threads at once, giving
    what ``segment`` gives each (it takes no labels)."""

    def segment_many(
        self, images: Sequence[NDArray[np.uint8]], threads: int
    ) -> list[Segmentation]: ...


def segment_batch(
    segmenter: Segmenter,
    images: Sequence[NDArray[np.uint8]],
    labels: Sequence[NDArray[np.uint8] | None] | None = None,
    threads: int = 1,
) -> list[Segmentation]:
    """The n images of one capture, in camera order: on ``threads`` threads where the
    segmenter can (``SupportsMany``), else one after another."""
    if threads > 1 and isinstance(segmenter, SupportsMany):
        return segmenter.segment_many(images, threads)
    labs = labels if labels is not None else [None] * len(images)
    return [segmenter.segment(im, lab) for im, lab in zip(images, labs, strict=True)]


@runtime_checkable
class SupportsSweepMany(Protocol):
    """A segmenter that sweeps a capture's images on several threads at once, giving what
    ``sweep`` gives each."""

    def sweep_many(
        self, images: Sequence[NDArray[np.uint8]], log_taus: Any, threads: int
    ) -> list[NDArray[np.float64]]: ...


def sweep_batch(
    segmenter: SupportsSweep, images: Sequence[NDArray[np.uint8]], log_taus: Any, threads: int = 1
) -> list[NDArray[np.float64]]:
    """Each image's p for every threshold (``SupportsSweep``): on ``threads`` threads
    where the segmenter can (``SupportsSweepMany``), else one after another."""
    if threads > 1 and isinstance(segmenter, SupportsSweepMany):
        return segmenter.sweep_many(images, log_taus, threads)
    return [segmenter.sweep(im, log_taus) for im in images]


def keep_largest(mask8: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Only the largest 8-connected component of a 0/255 mask."""
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask8, connectivity=8)
    if n <= 2:
        return mask8
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return np.where(lab == k, np.uint8(255), np.uint8(0))
