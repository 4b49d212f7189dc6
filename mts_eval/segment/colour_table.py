"""Exact per-colour table lookups over an image, in one compiled pass.

A table has one entry per 24-bit colour, indexed ``r | g << 8 | b << 16``. The pass reads
the RGB buffer itself: pixel i is the low three bytes of the little-endian 32-bit word at
byte 3i (the last pixel, whose word would run past the buffer, is read on its own), so no
widened copy is made.

A yes/no decision is kept as one bit per colour (2 MB, ``lookup_bits``) rather than one
byte (16 MB): the colours of an image touch 8 times fewer cache lines, so the table stays
in cache where another process crowds the shared cache. Measured on a 2-core VM, per
224 x 224 image (best of 15): 31 against 29 us alone, 33-35 against 48-56 us while the
other core reads at random through 24-96 MB. The bits are read as 32-bit words, bit
``c & 31`` of word ``c >> 5``: x86's bit test takes its offset modulo 32 from the pixel's
word as it is, one shift and mask fewer per pixel (28 against 31 us).
"""

from __future__ import annotations

import threading

import numba
import numpy as np
from numpy.typing import NDArray

from mts_eval.images import contiguous_rgb
from mts_eval.segment.base import require_rgb

_COLOUR = np.uint32(0xFFFFFF)


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _gather(words, last, table, out):  # type: ignore[no-untyped-def]
    for i in range(words.size):
        out[i] = table[words[i] & _COLOUR]
    out[words.size] = table[last]


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _gather_bits(words, last, bits32, out):  # type: ignore[no-untyped-def]
    """``out[i]`` = 255 where pixel i's bit is set, else 0 (colour c: bit ``c & 31`` of
    word ``c >> 5``; the word's top byte, the next pixel's red, shifts out). The bits are
    gathered as 0/1 and then negated in a second, vectorised pass: one instruction per
    pixel fewer in the gather (27 against 29 us)."""
    for i in range(words.size):
        w = words[i]
        out[i] = np.uint8((bits32[(w & _COLOUR) >> np.uint32(5)] >> (w & np.uint32(31))) & 1)
    out[words.size] = np.uint8((bits32[last >> 5] >> (last & 31)) & 1)
    for i in range(out.size):
        out[i] = np.uint8(0) - out[i]


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _shares_above(words, last, table, k):  # type: ignore[no-untyped-def]
    """For each level j < k, the share of pixels whose level ``v`` exceeds j, from their
    histogram (counted in 4 lanes, ``hist4[4 * v + lane]``, 8 pixels at a time).

    Blocks of 8 level-0 pixels (background) are skipped without a branch per pixel; the
    others look their levels up again (in cache now) and spread their increments over 4
    lanes, so runs of one level do not wait on each other's memory updates. The shares
    are the counts over the pixel count, each one float division, as numpy's
    ``counts / n`` gives them."""
    hist4 = np.zeros(1024, np.int64)
    hist4[4 * np.int64(table[last])] += 1
    n8 = words.size // 8
    for j in range(n8):
        seen = np.uint8(0)
        for q in range(8):
            seen |= table[words[8 * j + q] & _COLOUR]
        if seen:
            for q in range(8):
                hist4[4 * np.int64(table[words[8 * j + q] & _COLOUR]) + (q & 3)] += 1
    for i in range(8 * n8, words.size):
        hist4[4 * np.int64(table[words[i] & _COLOUR])] += 1
    shares = np.zeros(k, np.float64)
    above, n = 0, words.size + 1
    for level in range(255, 0, -1):  # level 0 counts for no threshold
        above += hist4[4 * level : 4 * level + 4].sum()
        if level <= k:
            shares[level - 1] = above / n
    return shares


_local = threading.local()


def _scratch(shape: tuple[int, ...]) -> NDArray[np.uint8]:
    """This thread's reusable image buffer."""
    buf: NDArray[np.uint8] | None = getattr(_local, "rgb", None)
    if buf is None or buf.shape != shape:
        buf = _local.rgb = np.empty(shape, np.uint8)
    return buf


def _words(rgb: NDArray[np.uint8], who: str) -> tuple[NDArray[np.uint32], int]:
    """The pixels as the compiled passes read them: an unaligned uint32 view holding
    pixel i in the low bytes of word i, for all but the last pixel, and the last pixel's
    table index.

    A view that is not contiguous (a rotated or BGR camera's message buffer, cold in
    memory) is first copied by one streaming OpenCV pass into a per-thread buffer, which
    the pass then reads from cache: measured faster than gathering from the view."""
    require_rgb(rgb, who)
    buf = rgb if rgb.flags.c_contiguous else contiguous_rgb(rgb, _scratch(rgb.shape))
    flat = buf.reshape(-1)
    words = np.ndarray((flat.size // 3 - 1,), np.uint32, buffer=flat, strides=(3,))
    r, g, b = flat[-3:].tolist()
    return words, r | g << 8 | b << 16


def lookup(table: NDArray[np.uint8], rgb: NDArray[np.uint8], who: str) -> NDArray[np.uint8]:
    """``table[colour]`` for every pixel (HxW)."""
    words, last = _words(rgb, who)
    out = np.empty(rgb.shape[:2], np.uint8)
    _gather(words, last, table, out.reshape(-1))
    return out


def lookup_bits(bits: NDArray[np.uint32], rgb: NDArray[np.uint8], who: str) -> NDArray[np.uint8]:
    """The 0/255 mask of the colours whose bit is set in ``bits`` (HxW)."""
    words, last = _words(rgb, who)
    out = np.empty(words.size + 1, np.uint8)
    _gather_bits(words, last, bits, out)
    return out.reshape(rgb.shape[:2])


def shares_above(
    table: NDArray[np.uint8], rgb: NDArray[np.uint8], k: int, who: str
) -> NDArray[np.float64]:
    """For each j < k, the share of the image's pixels with ``table[colour] > j``."""
    words, last = _words(rgb, who)
    shares: NDArray[np.float64] = _shares_above(words, last, table, k)
    return shares
