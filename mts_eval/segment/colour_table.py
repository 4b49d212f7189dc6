"""Exact per-colour decisions over an image, in compiled passes.

A colour is indexed ``r | g << 8 | b << 16``. The passes read the image's buffer itself
(pixel i at bytes 3i..3i+2, R, G, B or B, G, R), so no widened copy is made; a rotated or
BGR camera's view of its message buffer is read as the buffer lies (``_pixels``).

A decision (or a sweep's level) depends on the colour only, but most pixels of an image
are background that no table needs to be asked about. Each table carries the **colour
hull** of what it accepts (``colour_hull``): the least box in r, g, b, bounds on r - g,
g - b and b - r, and bounds on the share of r that g and b may reach, all taken from the
table itself, so they are exact. A first, vectorised pass tests every pixel against the
hull in 8-bit operations; a block of 8 pixels that has none inside is 0 without a lookup,
the others are looked up. Measured on a 2-core AMD EPYC VM per 224 x 224 image (best of
15; session 11, with session 19's figures after its changes), against one bit per colour
looked up for every pixel (the session-10 kernel):

- a noisy scene of green leaves and a red target: 17 us for the hull pass, 35 us in all
  (13.6 and 30), against 45 us;
- the simulator's view (brown ground, whose colours are near the target's: the
  differences alone let 46 % of its pixels through, the red shares 10 %): 40 against 36
  us (31-33); without the red shares it took 60 us, and the scene 29 us;
- a random image, every block inside the hull: about 70 us (67), what a plain lookup costs.

The yes/no table has two levels: per (g, b) the number of a distinct 256-bit row over r
(uint16, 128 KiB) and the distinct rows (32 B each; for the default Gaussian 1,338 rows,
42 KiB): 170 KiB in all, which stays in a core's cache beside another process that
crowds the shared cache, where one bit per colour (2 MiB) did not (1.0 against 1.7-1.9
times the time alone). Looking a pixel up is two loads: its row number at its g and b
bytes read as one uint16 (g | b << 8; a BGR buffer's b | g << 8 has a row-number table of
its own, the same transposed), then bit ``r & 31`` of word ``r >> 5`` of that row.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic
from numpy.typing import NDArray

from mts_eval.images import contiguous_rgb, layout
from mts_eval.segment.base import require_rgb
from mts_eval.segment.threads import parallel_ready

NOTHING = np.array([1, 0] * 6 + [0, 0], np.int16)  # the hull of no colour: r >= 1 and r <= 0
SHARE_STEPS = 32  # the red-share bounds in 32nds: r >> 1 ... r >> 5


def colour_hull(accepted: NDArray[np.bool_]) -> NDArray[np.int16]:
    """The bounds every colour of ``accepted`` (one bool per colour index) satisfies, as
    14 int16: the least (lo, hi) on r, g, b, r - g, g - b and b - r, then k_g and k_b,
    the largest k such that r - g >= r k / 32 (and r - b >= r k / 32) for every accepted
    colour with r > 0 (0 where one has g > r, or b > r).

    The last two separate a red target from brown and dark-orange background, which the
    differences alone do not (r - g >= 1 holds for both)."""
    a = accepted.reshape(256, 256, 256)  # [b, g, r]
    if not a.any():
        return NOTHING.copy()
    g_r, b_g, b_r = a.any(axis=0), a.any(axis=2), a.any(axis=1)
    g, r = np.nonzero(g_r)
    b, g2 = np.nonzero(b_g)
    b2, r2 = np.nonzero(b_r)
    spans = [r, g, b, r - g, g2 - b, b2 - r2]
    bounds = [int(f(x)) for x in spans for f in (np.min, np.max)]
    return np.array([*bounds, _red_share(r, g), _red_share(r2, b2)], np.int16)


def _red_share(r: NDArray[np.intp], y: NDArray[np.intp]) -> int:
    """The largest k in 0..31 with 32 (r - y) >= k r at every (r, y) with r > 0."""
    lit = r > 0
    if not lit.any():
        return SHARE_STEPS - 1  # every k holds
    k = int((SHARE_STEPS * (r[lit] - y[lit]) // r[lit]).min())
    return min(max(k, 0), SHARE_STEPS - 1)


@dataclass(frozen=True)
class DecisionTable:
    """A yes/no decision per colour: its ``hull``, and per (g, b) (``index``, at
    ``g | b << 8``; ``index_bgr`` the same at ``b | g << 8``) the number of its 256-bit
    row over r in ``rows`` (8 uint32 each)."""

    hull: NDArray[np.int16]
    index: NDArray[np.uint16]
    rows: NDArray[np.uint32]
    index_bgr: NDArray[np.uint16]

    @classmethod
    def of(cls, accepted: NDArray[np.bool_]) -> DecisionTable:
        """The table of one bool per colour index."""
        packed = np.packbits(accepted.reshape(65536, 256), axis=1, bitorder="little")
        # rows compared as 32-byte strings: 60 times faster than unique(axis=0)
        rows, index = np.unique(packed.view("V32").reshape(-1), return_inverse=True)
        words = rows.view("<u4").astype(np.uint32, copy=False)
        by_gb = index.reshape(256, 256).astype(np.uint16)  # [b, g]
        return cls(colour_hull(accepted), by_gb.reshape(-1), words, by_gb.T.copy().reshape(-1))

    @property
    def nbytes(self) -> int:
        """What a lookup may read: the row numbers (of one channel order) and the rows."""
        return int(self.index.nbytes + self.rows.nbytes)


@dataclass(frozen=True)
class LevelTable:
    """Per colour (``levels``, by colour index) how many of K thresholds it passes, and
    the ``hull`` of the colours that pass any."""

    hull: NDArray[np.int16]
    levels: NDArray[np.uint8]

    @classmethod
    def of(cls, levels: NDArray[np.uint8]) -> LevelTable:
        return cls(colour_hull(levels > 0), levels)


@numba.njit(inline="always")
def _diff_at_least(x, y, c):  # type: ignore[no-untyped-def]
    """x - y >= c for bytes x, y and c in -255..255, in 8-bit operations (saturating
    subtraction), which the compiler vectorises."""
    if c <= 0:
        k = np.uint8(-c)
        return np.uint8(y - min(y, k)) <= x
    k = np.uint8(c)
    return (x >= k) & (np.uint8(x - min(x, k)) >= y)


@numba.njit(inline="always")
def _share_masks(k):  # type: ignore[no-untyped-def]
    """0xFF or 0 for each of x >> 1 ... x >> 5 by the bits of k in 0..31 (16 = x >> 1)."""
    return [np.uint8(0xFF) if (k >> (5 - i)) & 1 else np.uint8(0) for i in range(1, 6)]


@numba.njit(inline="always")
def _share(x, m1, m2, m3, m4, m5):  # type: ignore[no-untyped-def]
    """A lower bound on x k / 32 for a byte x (``_share_masks(k)``), in 8-bit operations."""
    return np.uint8(
        (np.uint8(x >> 1) & m1)
        + (np.uint8(x >> 2) & m2)
        + (np.uint8(x >> 3) & m3)
        + (np.uint8(x >> 4) & m4)
        + (np.uint8(x >> 5) & m5)
    )


@numba.njit(inline="always")
def _inside(flat, hull, out, ro, bo):  # type: ignore[no-untyped-def]
    """``out[j]`` = 1 where pixel j (bytes 3j..3j+2 of ``flat``, r at byte ``ro`` and b at
    ``bo`` of them: constants once inlined, so each channel order compiles to its own
    vectorised loop) lies in ``hull``, else 0 (``colour_hull``).

    The two red shares are tested as one, ``r - min(r, max(g, b)) >= _share(r, k)`` with
    k the lesser of k_g and k_b (the built-in Gaussian's are equal): a lower bound on
    both, at most the shares' floor, so no accepted colour is left out; 13.6 against 15.3
    us per 224 x 224 for the two tests, and half the compile time of a loop for each."""
    r0, r1, g0, g1 = np.uint8(hull[0]), np.uint8(hull[1]), np.uint8(hull[2]), np.uint8(hull[3])
    b0, b1 = np.uint8(hull[4]), np.uint8(hull[5])
    rg0, rg1, gb0, gb1 = int(hull[6]), int(hull[7]), int(hull[8]), int(hull[9])
    br0, br1 = int(hull[10]), int(hull[11])
    m1, m2, m3, m4, m5 = _share_masks(min(int(hull[12]), int(hull[13])))
    for j in range(out.size):
        r, g, b = flat[3 * j + ro], flat[3 * j + 1], flat[3 * j + bo]
        box = (r >= r0) & (r <= r1) & (g >= g0) & (g <= g1) & (b >= b0) & (b <= b1)
        rg = _diff_at_least(r, g, rg0) & _diff_at_least(g, r, -rg1)
        gb = _diff_at_least(g, b, gb0) & _diff_at_least(b, g, -gb1)
        br = _diff_at_least(b, r, br0) & _diff_at_least(r, b, -br1)
        red = np.uint8(r - min(r, max(g, b))) >= _share(r, m1, m2, m3, m4, m5)
        out[j] = np.uint8(box & rg & gb & br & red)


# The hull pass compiled once per channel order, and called from the passes below rather
# than inlined into them (inlined, a sweep's gather took 41 against 35 us).
@numba.njit(cache=True, nogil=True, boundscheck=False)
def _inside_rgb(flat, hull, out):  # type: ignore[no-untyped-def]
    _inside(flat, hull, out, 0, 2)


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _inside_bgr(flat, hull, out):  # type: ignore[no-untyped-def]
    _inside(flat, hull, out, 2, 0)


def _unaligned_load(width: int) -> Any:
    """A compiled function reading the little-endian unsigned integer of ``width`` bits
    at byte ``offset`` of a uint8 array as one unaligned load (a pixel's bytes loaded one
    by one and joined took three or four instructions more)."""
    result = types.Integer.from_bitwidth(width, signed=False)

    @intrinsic
    def load(typingctx, buf, offset):  # type: ignore[no-untyped-def]
        if not (isinstance(buf, types.Array) and buf.dtype == types.uint8):
            return None
        sig = result(buf, types.intp)

        def codegen(context, builder, sig, args):  # type: ignore[no-untyped-def]
            data = context.make_array(sig.args[0])(context, builder, args[0]).data
            ptr = builder.bitcast(builder.gep(data, [args[1]]), ir.IntType(width).as_pointer())
            return builder.load(ptr, align=1)

        return sig, codegen

    return load


_load_u16, _load_u32 = _unaligned_load(16), _unaligned_load(32)


@numba.njit(inline="always")
def _colour(flat, i, ro, bo):  # type: ignore[no-untyped-def]
    """Pixel i's colour index: r | g << 8 | b << 16 (r at byte ``ro``, b at ``bo``): its
    three bytes and the next one read as a uint32, or byte by byte for the last pixel."""
    if 3 * i + 3 < flat.size:
        w = _load_u32(flat, 3 * i)
        if ro == 0:
            return w & np.uint32(0xFFFFFF)
        return ((w >> 16) & np.uint32(0xFF)) | (w & np.uint32(0xFF00)) | (w & np.uint32(0xFF)) << 16
    return (
        np.uint32(flat[3 * i + ro])
        | np.uint32(flat[3 * i + 1]) << 8
        | np.uint32(flat[3 * i + bo]) << 16
    )


@numba.njit(inline="always")
def _accepted(flat, i, index, rows, ro, bo):  # type: ignore[no-untyped-def]
    """1 if pixel i's colour is accepted, else 0: bit ``r & 31`` of word ``r >> 5`` of
    the row numbered at the pixel's g and b bytes read as one uint16 (g | b << 8 where r
    is at byte 0, ``index``; b | g << 8 where b is, ``index_bgr``)."""
    r = np.uint32(flat[3 * i + ro])
    row = np.uint32(index[_load_u16(flat, 3 * i + (1 if bo == 2 else 0))])
    return (rows[(row << np.uint32(3)) | (r >> np.uint32(5))] >> (r & np.uint32(31))) & 1


BYTE_ONES = np.uint64(0x0101010101010101)


@numba.njit(inline="always")
def _mask(flat, hull, index, rows, out, ro, bo, inside):  # type: ignore[no-untyped-def]
    """``out[i]`` = 255 where pixel i's colour is accepted, else 0, and how many are: the
    hull pass, then for each block of 8 pixels with any inside their 8 decisions, packed
    as the bytes of one word (which, times 255, is the block's mask, and times
    ``BYTE_ONES``, has their sum in its top byte). ``inside``: the hull pass of the
    channel order."""
    inside(flat, hull, out)
    n = out.size
    blocks = out[: n - n % 8].view(np.uint64)
    count = np.uint64(0)
    for k in range(blocks.size):
        if blocks[k]:
            b = np.uint64(0)
            for q in range(8):
                b |= np.uint64(_accepted(flat, 8 * k + q, index, rows, ro, bo)) << np.uint64(8 * q)
            blocks[k] = b * np.uint64(255)
            count += (b * BYTE_ONES) >> np.uint64(56)
    for i in range(n - n % 8, n):
        bit = _accepted(flat, i, index, rows, ro, bo)
        count += np.uint64(bit)
        out[i] = np.uint8(0) - np.uint8(bit)
    return count


MOSTLY_INSIDE = 0.5  # a sample's share inside the hull above which every pixel is looked up


@numba.njit(inline="always")
def _gather(flat, hull, table, out, ro, bo, inside):  # type: ignore[no-untyped-def]
    """``out[i]`` = ``table[colour of pixel i]``: 0 outside the hull (of the colours whose
    entry is not 0), the table's entry for the pixels inside, found block by block of 8.

    A wide hull (a sweep's lowest threshold) may hold most of an image's background: the
    hull is first tested on the middle eighth of the pixels, and where more than
    MOSTLY_INSIDE of them are inside, every pixel is looked up without the hull pass
    (on the simulator's view for 16 thresholds: 64 against 84 us; the session-10 kernel
    took 67). Either way the levels are the table's."""
    n = out.size
    lo, hi = (7 * n) // 16, (9 * n) // 16
    inside(flat[3 * lo : 3 * hi], hull, out[lo:hi])
    if hi > lo and out[lo:hi].sum() > MOSTLY_INSIDE * (hi - lo):
        for i in range(n):
            out[i] = table[_colour(flat, i, ro, bo)]
        return
    inside(flat[: 3 * lo], hull, out[:lo])  # the middle eighth is tested already
    inside(flat[3 * hi :], hull, out[hi:])
    blocks = out[: n - n % 8].view(np.uint64)
    for k in range(blocks.size):
        if blocks[k]:
            for i in range(8 * k, 8 * k + 8):
                if out[i]:
                    out[i] = table[_colour(flat, i, ro, bo)]
    for i in range(n - n % 8, n):
        out[i] = table[_colour(flat, i, ro, bo)]


@numba.njit(inline="always")
def _shares_above(levels, k):  # type: ignore[no-untyped-def]
    """For each level j < k, the share of pixels whose level exceeds j, from their
    histogram.

    Of the levels gathered (``_gather``, into ``levels``), the blocks of 8 with any
    above 0 are counted in 8 lanes (``hist[q, level]`` for pixel q of a block),
    so runs of one level do not wait on each other's memory updates: 40 against 80 us per
    224 x 224 scene counting as each level is looked up. The shares are the counts over
    the pixel count, each one float division, as numpy's ``counts / n`` gives them."""
    hist = np.zeros((8, 256), np.int64)
    n = levels.size
    blocks = levels[: n - n % 8].view(np.uint64)
    for j in range(blocks.size):
        if blocks[j]:
            for q in range(8):
                hist[q, levels[8 * j + q]] += 1
    for i in range(n - n % 8, n):
        hist[0, levels[i]] += 1
    shares = np.zeros(k, np.float64)
    above = 0
    for level in range(255, 0, -1):  # level 0 counts for no threshold
        above += hist[:, level].sum()
        if level <= k:
            shares[level - 1] = above / n
    return shares


# Each pass compiled once per channel order (r at byte 0 and b at 2, or the reverse): a
# branch on the order inside one compiled function cost 3-18 % (its loops vectorise less).
# They take the image's buffer as an H x W x 3 array and the results' as H x W (or a
# pixel count): flattened here rather than by numpy, 0.4 us a call less.
@numba.njit(cache=True, nogil=True, boundscheck=False)
def _mask_rgb(img, hull, index, rows, out):  # type: ignore[no-untyped-def]
    return _mask(img.reshape(-1), hull, index, rows, out.reshape(-1), 0, 2, _inside_rgb)


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _mask_bgr(img, hull, index, rows, out):  # type: ignore[no-untyped-def]
    return _mask(img.reshape(-1), hull, index, rows, out.reshape(-1), 2, 0, _inside_bgr)


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _gather_rgb(img, hull, table, out):  # type: ignore[no-untyped-def]
    _gather(img.reshape(-1), hull, table, out.reshape(-1), 0, 2, _inside_rgb)


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _gather_bgr(img, hull, table, out):  # type: ignore[no-untyped-def]
    _gather(img.reshape(-1), hull, table, out.reshape(-1), 2, 0, _inside_bgr)


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _shares_above_rgb(img, hull, table, k):  # type: ignore[no-untyped-def]
    levels = np.empty(img.shape[0] * img.shape[1], np.uint8)
    _gather(img.reshape(-1), hull, table, levels, 0, 2, _inside_rgb)
    return _shares_above(levels, k)


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _shares_above_bgr(img, hull, table, k):  # type: ignore[no-untyped-def]
    levels = np.empty(img.shape[0] * img.shape[1], np.uint8)
    _gather(img.reshape(-1), hull, table, levels, 2, 0, _inside_bgr)
    return _shares_above(levels, k)


_local = threading.local()


def _scratch(shape: tuple[int, ...]) -> NDArray[np.uint8]:
    """This thread's reusable image buffer."""
    buf: NDArray[np.uint8] | None = getattr(_local, "rgb", None)
    if buf is None or buf.shape != shape:
        buf = _local.rgb = np.empty(shape, np.uint8)
    return buf


def _pixels(
    rgb: NDArray[np.uint8], who: str, own: bool = False
) -> tuple[NDArray[np.uint8], bool, int | None]:
    """The buffer the compiled passes read (C-contiguous H x W x 3: pixel i at bytes
    3i..3i+2), whether it holds B, G, R, and the cv2.flip code taking its pixel grid to
    the image's (None: the same grid).

    A rotated or BGR camera's image is a view of its message buffer with axes reversed:
    the passes read that buffer as it lies, and the per-pixel results are flipped back as
    a view (``_on_grid``), so no pixel is copied. Any other layout (a 90-degree rotation,
    padded rows) is first copied by one OpenCV pass into a per-thread buffer (with
    ``own``, a buffer of its own: several images are then read at once).

    The buffer is handed out read-only, as a message's is: a kernel is compiled for one
    array type only, not again for a writable image (3-4 s a kernel)."""
    require_rgb(rgb, who)
    if rgb.flags.c_contiguous:
        buf, bgr, flip = rgb, False, None
    elif (lay := layout(rgb)) is None:
        buf, bgr, flip = contiguous_rgb(rgb, None if own else _scratch(rgb.shape)), False, None
    else:
        buf, bgr, flip = lay
    if buf.flags.writeable:
        buf = buf.view()
        buf.flags.writeable = False
    return buf, bgr, flip


def _on_grid(out: NDArray[np.uint8], flip: int | None) -> NDArray[np.uint8]:
    """Per-pixel results computed on the buffer's grid, as a view on the image's."""
    if flip is None:
        return out
    return out[::-1, ::-1] if flip == -1 else out[::-1] if flip == 0 else out[:, ::-1]


def lookup(table: LevelTable, rgb: NDArray[np.uint8], who: str) -> NDArray[np.uint8]:
    """Each pixel's level (HxW)."""
    buf, bgr, flip = _pixels(rgb, who)
    out = np.empty(rgb.shape[:2], np.uint8)
    (_gather_bgr if bgr else _gather_rgb)(buf, table.hull, table.levels, out)
    return _on_grid(out, flip)


def decide(table: DecisionTable, rgb: NDArray[np.uint8], who: str) -> tuple[NDArray[np.uint8], int]:
    """The 0/255 mask of the pixels whose colour ``table`` accepts (HxW), and their count."""
    buf, bgr, flip = _pixels(rgb, who)
    out = np.empty(rgb.shape[:2], np.uint8)
    mask, index = (_mask_bgr, table.index_bgr) if bgr else (_mask_rgb, table.index)
    count = mask(buf, table.hull, index, table.rows, out)
    return _on_grid(out, flip), int(count)


MANY = 9  # images per compiled call: a tuple's length is compiled for, so fewer are padded
_NO_IMAGE = np.zeros((0, 0, 3), np.uint8)
_NO_IMAGE.flags.writeable = False
T = TypeVar("T")


@numba.njit(cache=True, nogil=True, parallel=True, boundscheck=False)
def _mask_many(bufs, bgr, hull, index, index_bgr, rows, outs, counts):  # type: ignore[no-untyped-def]
    """``_mask_rgb`` or ``_mask_bgr`` of each buffer of a tuple (by ``bgr``), the images
    shared among numba's threads (``decide_many``)."""
    for k in numba.prange(len(bufs)):
        if bgr[k]:
            counts[k] = _mask_bgr(bufs[k], hull, index_bgr, rows, outs[k])
        else:
            counts[k] = _mask_rgb(bufs[k], hull, index, rows, outs[k])


def decide_many(
    table: DecisionTable, images: Sequence[NDArray[np.uint8]], who: str, threads: int
) -> list[tuple[NDArray[np.uint8], int]]:
    """``decide`` of each image, the same masks and counts, the images segmented on
    ``threads`` threads at once (one compiled call: threads of Python around each image's
    30-60 us pass hold the GIL, and gave 1.05 times one thread). With one thread, or one
    image, it is ``decide`` in turn."""
    if threads <= 1 or len(images) <= 1 or not parallel_ready(threads):
        return [decide(table, im, who) for im in images]
    return _in_calls(images, threads, lambda chunk: _decide_many(table, chunk, who))


def _in_calls(
    images: Sequence[NDArray[np.uint8]],
    threads: int,
    call: Callable[[Sequence[NDArray[np.uint8]]], list[T]],
) -> list[T]:
    """``call`` on each MANY images in turn, on ``threads`` of numba's threads."""
    numba.set_num_threads(threads)
    out: list[T] = []
    for start in range(0, len(images), MANY):
        out += call(images[start : start + MANY])
    return out


def _decide_many(
    table: DecisionTable, images: Sequence[NDArray[np.uint8]], who: str
) -> list[tuple[NDArray[np.uint8], int]]:
    """``decide_many`` of at most MANY images, in one call of ``_mask_many``."""
    bufs, bgr, flips = _buffers(images, who)
    outs = [np.empty(rgb.shape[:2], np.uint8) for rgb in images]
    outs += [np.empty((0, 0), np.uint8)] * (MANY - len(images))
    counts = np.empty(MANY, np.int64)
    _mask_many(bufs, bgr, table.hull, table.index, table.index_bgr, table.rows, tuple(outs), counts)
    return [(_on_grid(outs[k], flips[k]), int(counts[k])) for k in range(len(images))]


def _buffers(
    images: Sequence[NDArray[np.uint8]], who: str
) -> tuple[tuple[NDArray[np.uint8], ...], NDArray[np.bool_], list[int | None]]:
    """The read-only buffers of at most MANY images (``_pixels``, each its own), padded
    to MANY with empty ones (a tuple's length is compiled for); which hold B, G, R; and
    each image's flip."""
    bufs, bgr, flips = [_NO_IMAGE] * MANY, np.zeros(MANY, np.bool_), []
    for k, rgb in enumerate(images):
        bufs[k], bgr[k], flip = _pixels(rgb, who, own=True)
        flips.append(flip)
    return tuple(bufs), bgr, flips


@numba.njit(cache=True, nogil=True, parallel=True, boundscheck=False)
def _shares_many(bufs, bgr, hull, levels, k, out):  # type: ignore[no-untyped-def]
    """``_shares_above_rgb`` or ``_bgr`` of each non-empty buffer of a tuple, as rows of
    ``out``, the images shared among numba's threads (``shares_above_many``)."""
    for i in numba.prange(len(bufs)):
        if bufs[i].size == 0:  # a padding slot
            continue
        if bgr[i]:
            shares = _shares_above_bgr(bufs[i], hull, levels, k)
        else:
            shares = _shares_above_rgb(bufs[i], hull, levels, k)
        for j in range(k):  # not out[i] = shares: an array expression, another parfor
            out[i, j] = shares[j]


def shares_above_many(
    table: LevelTable, images: Sequence[NDArray[np.uint8]], k: int, who: str, threads: int
) -> list[NDArray[np.float64]]:
    """``shares_above`` of each image, the same shares, on ``threads`` threads at once
    (as ``decide_many``)."""
    if threads <= 1 or len(images) <= 1 or not parallel_ready(threads):
        return [shares_above(table, im, k, who) for im in images]

    def call(chunk: Sequence[NDArray[np.uint8]]) -> list[NDArray[np.float64]]:
        bufs, bgr, _ = _buffers(chunk, who)
        shares = np.zeros((MANY, k), np.float64)
        _shares_many(bufs, bgr, table.hull, table.levels, k, shares)
        return list(shares[: len(chunk)])

    return _in_calls(images, threads, call)


def shares_above(
    table: LevelTable, rgb: NDArray[np.uint8], k: int, who: str
) -> NDArray[np.float64]:
    """For each j < k, the share of the image's pixels with a level above j."""
    buf, bgr, _ = _pixels(rgb, who)  # a share does not depend on the grid
    kernel = _shares_above_bgr if bgr else _shares_above_rgb
    shares: NDArray[np.float64] = kernel(buf, table.hull, table.levels, k)
    return shares
