"""MCAP chunk CRCs checked on a worker thread, ahead of the reader.

One compiled loop (numba, without the GIL) calls ISA-L's CRC-32 (the function that
``isal_zlib.crc32`` wraps) on every stored chunk in the order the reader opens them, and
marks each chunk good or bad; the reader takes a chunk only once it is marked. A Python
worker thread would need the GIL back after every chunk, which the reading thread holds:
measured, it saved about a third of the check's cost, this loop all of it.

The loop is used only where numba is loaded already (by a segmenter): numba's first call
in a process costs about 0.4 s, more than checking a few GB of chunks in line. Without
it, or without ISA-L's symbol, ``checker`` gives None and the reader checks each chunk
itself. Either way no chunk is handed out unchecked.
"""

from __future__ import annotations

import ctypes
import sys
import threading
import time
from collections.abc import Sequence
from functools import cache
from typing import Any

import numpy as np

PENDING, GOOD, BAD = 0, 1, 2


@cache
def _isal_crc32() -> Any:
    """ISA-L's ``crc32_gzip_refl(init, address, length)`` (zlib's CRC-32), or None."""
    try:
        from isal import isal_zlib

        fn = ctypes.CDLL(isal_zlib.__file__).crc32_gzip_refl
    except (ImportError, OSError, AttributeError):
        return None
    fn.argtypes = (ctypes.c_uint32, ctypes.c_uint64, ctypes.c_uint64)
    fn.restype = ctypes.c_uint32
    return fn


@cache
def _kernel() -> Any:
    import numba

    @numba.njit(nogil=True, cache=True)
    def check(crc, buf, starts, sizes, expected, state, stop):
        """state[j] = GOOD or BAD: the CRC-32 of buf[starts[j]:][:sizes[j]] against
        expected[j], for each chunk still PENDING, until stop[0] is set."""
        base = buf.ctypes.data
        for j in range(starts.size):
            if stop[0]:
                return
            if state[j] == PENDING:
                got = crc(np.uint32(0), np.uint64(base + starts[j]), np.uint64(sizes[j]))
                state[j] = GOOD if got == expected[j] else BAD

    # compiled (or loaded from numba's cache) here, in the caller's thread: a process
    # forked while the worker held numba's compiler lock would inherit it held
    none, no = np.frombuffer(b"\0", np.uint8), np.zeros(0, np.int64)
    check(_isal_crc32(), none, no, no, no.astype(np.uint32), none[:0].copy(), np.zeros(1, np.uint8))
    return check


class Checker:
    """The chunks' CRCs (``spans``: start, size and expected CRC, in reading order) being
    checked on a worker thread."""

    def __init__(self, buf: memoryview, spans: Sequence[tuple[int, int, int]]) -> None:
        starts, sizes, expected = (np.array(v, np.int64) for v in zip(*spans, strict=True))
        self.state = np.where(expected == 0, GOOD, PENDING).astype(np.uint8)  # 0: not stored
        self.stop = np.zeros(1, np.uint8)
        self.ended = False  # the worker returned (or failed: chunks left PENDING)
        args = (np.frombuffer(buf, np.uint8), starts, sizes, expected.astype(np.uint32))
        threading.Thread(target=self._work, args=args, daemon=True).start()

    def _work(self, *args: Any) -> None:
        try:
            _kernel()(_isal_crc32(), *args, self.state, self.stop)
        finally:
            self.ended = True  # an exception (numba's, say) is printed by threading

    def good(self, j: int) -> bool | None:
        """Whether chunk j's records match its CRC, waiting for the worker to get there;
        None if the worker ended without checking it (the reader then checks it)."""
        while self.state[j] == PENDING:
            if self.ended:
                return None if self.state[j] == PENDING else bool(self.state[j] == GOOD)
            time.sleep(20e-6)
        return bool(self.state[j] == GOOD)

    def close(self) -> None:
        self.stop[0] = 1


def checker(buf: memoryview, spans: Sequence[tuple[int, int, int]]) -> Checker | None:
    """A Checker of ``spans`` of ``buf``, or None where the reader should check each chunk
    itself (no spans, numba not loaded, no ISA-L symbol)."""
    if not spans or "numba" not in sys.modules or _isal_crc32() is None:
        return None
    return Checker(buf, spans)
