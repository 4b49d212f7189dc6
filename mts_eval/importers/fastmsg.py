"""Direct parsers for the messages a trial is made of, in ROS 1 and little-endian CDR.

sensor_msgs/Image, tf2_msgs/TFMessage and sensor_msgs/JointState are nearly all of a
trial's messages, and std_msgs/String holds its metadata. Reading their fields with
``struct`` (and the pixels as a numpy view of the message buffer) avoids a general
deserialiser's per-message and per-open cost. The results mirror rosbags' message objects
field for field. Anything unexpected (another byte order, a short or over-long buffer)
returns None and the caller falls back to rosbags.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

IMAGE_TYPE = "sensor_msgs/msg/Image"
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<II")
_STAMP_CDR = struct.Struct("<iI")  # builtin_interfaces/Time: int32 sec
_POSE7 = struct.Struct("<7d")
_HWN = struct.Struct("<III")  # height, width, encoding length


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


class Vector3(NamedTuple):
    x: float
    y: float
    z: float


class Quaternion(NamedTuple):
    x: float
    y: float
    z: float
    w: float


class Transform(NamedTuple):
    translation: Vector3
    rotation: Quaternion


class TransformStamped(NamedTuple):
    header: Header
    child_frame_id: str
    transform: Transform


class TFMessage(NamedTuple):
    transforms: list[TransformStamped]


class JointStateMsg(NamedTuple):
    header: Header
    name: list[str]
    position: NDArray[np.float64]
    velocity: NDArray[np.float64]
    effort: NDArray[np.float64]


class StringMsg(NamedTuple):
    data: str


class _ShortError(Exception):
    """The buffer does not hold what the parser expects."""


class _Cursor:
    """Reads fields in order; CDR aligns each primitive to its size from byte 4."""

    def __init__(self, raw: bytes | memoryview, cdr: bool) -> None:
        self.buf = memoryview(raw)
        self.cdr = cdr
        if cdr and bytes(self.buf[:2]) != b"\x00\x01":  # little-endian CDR only
            raise _ShortError
        self.base = self.pos = 4 if cdr else 0

    def align(self, n: int) -> None:
        if self.cdr:
            self.pos = self.base + ((self.pos - self.base + n - 1) & -n)

    def unpack(self, fmt: struct.Struct, size: int) -> tuple[Any, ...]:
        self.align(size)
        values = fmt.unpack_from(self.buf, self.pos)
        self.pos += fmt.size
        return values

    def u32(self) -> int:
        return int(self.unpack(_U32, 4)[0])

    def string(self) -> str:
        n = self.u32()
        end = self.pos + n
        if end > len(self.buf):
            raise _ShortError
        text = bytes(self.buf[self.pos : end - (1 if self.cdr and n else 0)]).decode()
        self.pos = end
        return text

    def header(self) -> Header:
        if not self.cdr:
            self.pos += 4  # seq
        sec, nsec = self.unpack(_STAMP_CDR if self.cdr else _STAMP, 4)
        return Header(Stamp(sec, nsec), self.string())

    def array(self, dtype: str, itemsize: int) -> NDArray[Any]:
        n = self.u32()
        if n:  # CDR aligns the elements, not an empty sequence
            self.align(itemsize)
        if self.pos + n * itemsize > len(self.buf):
            raise _ShortError
        out = np.frombuffer(self.buf, dtype, count=n, offset=self.pos)
        self.pos += n * itemsize
        return out

    def done(self) -> bool:
        """All bytes read (CDR may pad the end to a multiple of 4)."""
        rest = len(self.buf) - self.pos
        return rest == 0 or (self.cdr and 0 <= rest < 4)


def _tf(c: _Cursor) -> TFMessage:
    out = []
    for _ in range(c.u32()):
        header, child = c.header(), c.string()
        x, y, z, qx, qy, qz, qw = c.unpack(_POSE7, 8)
        out.append(
            TransformStamped(header, child, Transform(Vector3(x, y, z), Quaternion(qx, qy, qz, qw)))
        )
    return TFMessage(out)


def _joint_state(c: _Cursor) -> JointStateMsg:
    header = c.header()
    names = [c.string() for _ in range(c.u32())]
    return JointStateMsg(header, names, c.array("<f8", 8), c.array("<f8", 8), c.array("<f8", 8))


def _string(c: _Cursor) -> StringMsg:
    return StringMsg(c.string())


PARSERS: dict[str, Callable[[_Cursor], Any]] = {
    "std_msgs/msg/String": _string,
    "tf2_msgs/msg/TFMessage": _tf,
    "tf/msg/tfMessage": _tf,
    "sensor_msgs/msg/JointState": _joint_state,
}


FAST_TYPES = frozenset({IMAGE_TYPE, *PARSERS})  # what fast_parse reads


def parse_image(raw: bytes | memoryview, cdr: bool) -> ImageMsg | None:
    """A serialised sensor_msgs/Image, or None if the bytes are not as expected.

    Straight-line code rather than the cursor: images are most messages of a trial."""
    buf = memoryview(raw)
    try:
        if cdr:
            if bytes(buf[:2]) != b"\x00\x01":
                return None
            base = pos = 4
        else:
            base, pos = 0, 4  # skip the header's seq
        sec, nsec = (_STAMP_CDR if cdr else _STAMP).unpack_from(buf, pos)
        (n,) = _U32.unpack_from(buf, pos + 8)
        frame = bytes(buf[pos + 12 : pos + 12 + n - (1 if cdr and n else 0)]).decode()
        pos += 12 + n
        if cdr:
            pos = base + ((pos - base + 3) & -4)
        height, width, n = _HWN.unpack_from(buf, pos)
        encoding = bytes(buf[pos + 12 : pos + 12 + n - (1 if cdr and n else 0)]).decode()
        pos += 12 + n
        is_bigendian = buf[pos]
        pos += 1
        if cdr:
            pos = base + ((pos - base + 3) & -4)
        step, n = _STAMP.unpack_from(buf, pos)
        pos += 8
        rest = len(buf) - pos - n
        if rest < 0 or rest > (3 if cdr else 0):
            return None
        data = np.frombuffer(buf, np.uint8, count=n, offset=pos)
    except (struct.error, UnicodeDecodeError, ValueError, IndexError):
        return None
    return ImageMsg(
        Header(Stamp(sec, nsec), frame), height, width, encoding, is_bigendian, step, data
    )


def fast_parse(msgtype: str, raw: bytes | memoryview, cdr: bool) -> Any | None:
    """The message parsed directly, or None (not a type parsed here, or unexpected bytes)."""
    if msgtype == IMAGE_TYPE:
        return parse_image(raw, cdr)
    parser = PARSERS.get(msgtype)
    if parser is None:
        return None
    try:
        c = _Cursor(raw, cdr)
        msg = parser(c)
    except (_ShortError, struct.error, UnicodeDecodeError, ValueError, IndexError):
        return None
    return msg if c.done() else None
