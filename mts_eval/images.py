"""Image memory layouts: importers hand out numpy views of message buffers (rows or
columns flipped for a rotated camera, channels reversed for BGR); ``contiguous_rgb``
copies such a view to contiguous RGB in one OpenCV pass."""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np
from numpy.typing import NDArray


class Layout(NamedTuple):
    """How an HxWx3 view maps onto a C-contiguous buffer ``base``: ``bgr`` when the
    buffer holds B, G, R; ``flip`` the cv2.flip code taking the buffer's pixel grid to the
    view's (0 rows, 1 columns, -1 both), or None when they coincide."""

    base: NDArray[np.uint8]
    bgr: bool
    flip: int | None


_REVERSED, _ALL = slice(None, None, -1), slice(None)
# per (rows, columns, channels) reversed: the index undoing it, and the flip code
_UNDO = {
    (r, c, ch): tuple(_REVERSED if rev else _ALL for rev in (r, c, ch))
    for r in (False, True)
    for c in (False, True)
    for ch in (False, True)
}
_FLIP = {(True, True): -1, (True, False): 0, (False, True): 1, (False, False): None}


def layout(img: NDArray[np.uint8]) -> Layout | None:
    """The Layout of a 3-channel uint8 image that is a contiguous buffer with some axes
    reversed; None for anything else (another dtype, a 90-degree rotation, ...). Asked
    once per image segmented: 2.7 us (3.5 with a frozen dataclass and the index built per
    call)."""
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        return None
    s0, s1, s2 = img.strides
    key = (s0 < 0, s1 < 0, s2 < 0)
    base = img[_UNDO[key]] if any(key) else img  # slicing: 14 us with np.flip
    if not base.flags.c_contiguous:
        return None
    return Layout(base, key[2], _FLIP[key[:2]])


def contiguous_rgb(
    img: NDArray[np.uint8], out: NDArray[np.uint8] | None = None
) -> NDArray[np.uint8]:
    """``img`` as a C-contiguous array (written into ``out`` when given): itself when it
    already is one, else one OpenCV pass for flipped / channel-reversed views, else
    numpy's copy."""
    if img.flags.c_contiguous and out is None:
        return img
    dst = np.empty(img.shape, np.uint8) if out is None else out
    lay = layout(img)
    if lay is None or not (lay.bgr or lay.flip is not None):
        np.copyto(dst, img)
    elif lay.bgr and lay.flip == -1:  # reversing the whole buffer: rotate 180, BGR -> RGB
        cv2.flip(lay.base.reshape(1, -1), 1, dst=dst.reshape(1, -1))
    elif lay.bgr:
        cv2.cvtColor(lay.base, cv2.COLOR_BGR2RGB, dst=dst)
        if lay.flip is not None:
            cv2.flip(dst, lay.flip, dst=dst)
    else:  # not reversed: flipped (the first branch took the rest)
        assert lay.flip is not None
        cv2.flip(lay.base, lay.flip, dst=dst)
    return dst
