"""Exact per-colour table lookups over an image, in one compiled pass.

A table has one entry per 24-bit colour, indexed ``r | g << 8 | b << 16``. The image's
buffer is read where it lies: the pixel at byte 3i is the top three bytes of the
little-endian 32-bit word at byte 3i - 1 (pixel 0 is read on its own), so no widened
copy is made; a BGR buffer has its bytes swapped in the same pass, and a flipped view
(how importers hand out rotated cameras) is read in buffer order and its result flipped.
"""

from __future__ import annotations

import threading
from typing import NamedTuple

import cv2
import numba
import numpy as np
from numpy.typing import NDArray

from mts_eval.images import contiguous_rgb, layout
from mts_eval.segment.base import check_rgb


@numba.njit(inline="always")
def _index(word: int, bgr: bool) -> int:
    """The table index of the pixel in a word's top three bytes."""
    w = np.int64(word)  # one integer type throughout (numba widens uint32/int64 mixes to float)
    if bgr:
        return (w >> 24) | ((w >> 8) & 0xFF00) | ((w << 8) & 0xFF0000)
    return w >> 8


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _gather(words, first, table, out, bgr):  # type: ignore[no-untyped-def]
    out[0] = table[first]
    for i in range(words.size):
        out[i + 1] = table[_index(words[i], bgr)]


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _histogram(words, first, table, hist4, bgr):  # type: ignore[no-untyped-def]
    """The histogram of the pixels' levels ``v`` (bin 0 left empty), counted in 4 lanes
    (``hist4[4 * v + lane]``) 8 pixels at a time.

    Blocks of 8 level-0 pixels (background) are skipped without a branch per pixel; the
    others spread their increments over 4 lanes, so runs of one level do not wait on
    each other's memory updates."""
    hist4[4 * np.int64(table[first])] += 1
    block = np.empty(8, np.int64)
    n8 = words.size // 8
    for j in range(n8):
        seen = 0
        for k in range(8):
            v = np.int64(table[_index(words[8 * j + k], bgr)])
            block[k] = v
            seen |= v
        if seen:
            for k in range(8):
                hist4[4 * block[k] + (k & 3)] += 1
    for i in range(8 * n8, words.size):
        hist4[4 * np.int64(table[_index(words[i], bgr)])] += 1
    hist = np.zeros(256, np.int64)
    for v in range(1, 256):  # level 0 counts for no threshold
        hist[v] = hist4[4 * v] + hist4[4 * v + 1] + hist4[4 * v + 2] + hist4[4 * v + 3]
    return hist


class _Pixels(NamedTuple):
    """An image's buffer as the compiled passes read it."""

    words: NDArray[np.uint32]  # unaligned view: pixel i + 1 in the top bytes of word i
    first: int  # pixel 0's table index
    bgr: bool
    flip: int | None  # cv2.flip code from the buffer's grid to the image's
    shape: tuple[int, int]  # the buffer's (height, width)


_local = threading.local()


def _scratch(shape: tuple[int, ...]) -> NDArray[np.uint8]:
    """This thread's reusable image buffer."""
    buf: NDArray[np.uint8] | None = getattr(_local, "rgb", None)
    if buf is None or buf.shape != shape:
        buf = _local.rgb = np.empty(shape, np.uint8)
    return buf


def _pixels(rgb: NDArray[np.uint8], who: str) -> _Pixels:
    lay = (layout(rgb) if rgb.size else None) or layout(check_rgb(rgb, who))
    assert lay is not None  # a contiguous RGB image always has a layout
    if lay.bgr or lay.flip is not None:
        # A flipped / BGR view (a rotated camera's message buffer, cold in memory): one
        # streaming OpenCV copy into a warm buffer, then the gather reads it from cache;
        # measured faster than gathering from the view in place.
        lay = layout(contiguous_rgb(rgb, _scratch(rgb.shape)))
        assert lay is not None
    flat = lay.base.reshape(-1)
    n = flat.size // 3
    words = np.ndarray((n - 1,), np.uint32, buffer=flat, offset=2, strides=(3,))
    c0, c1, c2 = flat[:3].tolist()
    first = (c2 | c1 << 8 | c0 << 16) if lay.bgr else (c0 | c1 << 8 | c2 << 16)
    h, w = lay.base.shape[:2]
    return _Pixels(words, first, lay.bgr, lay.flip, (h, w))


def lookup(table: NDArray[np.uint8], rgb: NDArray[np.uint8], who: str) -> NDArray[np.uint8]:
    """``table[colour]`` for every pixel, HxW in the image's own grid."""
    px = _pixels(rgb, who)
    out = np.empty(px.shape, np.uint8)
    _gather(px.words, px.first, table, out.reshape(-1), px.bgr)
    return out if px.flip is None else cv2.flip(out, px.flip)


def level_histogram(table: NDArray[np.uint8], rgb: NDArray[np.uint8], who: str) -> NDArray:
    """The 256-bin histogram of ``table[colour]`` over the image (bin 0 left empty)."""
    px = _pixels(rgb, who)
    hist: NDArray[np.int64] = _histogram(
        px.words, px.first, table, np.zeros(1024, np.int64), px.bgr
    )
    return hist
