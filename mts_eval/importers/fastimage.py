"""A direct parser for sensor_msgs/Image in ROS 1 and little-endian CDR serialisation.

Images are most of a trial's bytes; reading their few header fields with ``struct`` and
taking the pixels as a numpy view of the message buffer avoids a general deserialiser's
per-message cost. Anything unexpected returns None and the caller falls back to rosbags.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

IMAGE_TYPE = "sensor_msgs/msg/Image"
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<II")
_STAMP_CDR = struct.Struct("<iI")  # builtin_interfaces/Time: int32 sec


class Stamp(NamedTuple):
    sec: int
    nanosec: int


class Header(NamedTuple):
    stamp: Stamp
    frame_id: str


class ImageMsg(NamedTuple):
    """The fields of sensor_msgs/Image that the importers read."""

    header: Header
    height: int
    width: int
    encoding: str
    is_bigendian: int
    step: int
    data: NDArray[np.uint8]


def _string(buf: memoryview, pos: int, cdr: bool) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    text = bytes(buf[pos : pos + n - (1 if cdr and n else 0)]).decode()
    return text, pos + n


def _align(pos: int, base: int) -> int:
    return base + ((pos - base + 3) & ~3)


def parse_image(raw: bytes | memoryview, cdr: bool) -> ImageMsg | None:
    """Parse a serialised sensor_msgs/Image; None if the bytes are not as expected."""
    buf = memoryview(raw)
    try:
        if cdr:
            if bytes(buf[:2]) != b"\x00\x01":  # only little-endian CDR takes this path
                return None
            base = pos = 4
        else:
            base, pos = 0, 4  # skip the header's seq
        sec, nsec = (_STAMP_CDR if cdr else _STAMP).unpack_from(buf, pos)
        frame, pos = _string(buf, pos + 8, cdr)
        if cdr:
            pos = _align(pos, base)
        height, width = _STAMP.unpack_from(buf, pos)
        encoding, pos = _string(buf, pos + 8, cdr)
        is_bigendian = buf[pos]
        pos += 1
        if cdr:
            pos = _align(pos, base)
        (step,) = _U32.unpack_from(buf, pos)
        (n,) = _U32.unpack_from(buf, pos + 4)
        pos += 8
        if pos + n > len(buf):
            return None
        data = np.frombuffer(buf, np.uint8, count=n, offset=pos)
    except (struct.error, UnicodeDecodeError, ValueError, IndexError):
        return None
    return ImageMsg(
        Header(Stamp(sec, nsec), frame), height, width, encoding, is_bigendian, step, data
    )
