"""sensor_msgs Image / CompressedImage to the model's arrays (RGB uint8, float32 metres).

Raw rgb8 images without rotation are numpy views of the message buffer; any other
encoding or a rotation takes one OpenCV conversion into a contiguous array (which every
segmenter needs anyway). Each failure names the topic and the time.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from mts_eval.errors import MtsError

COLOUR = {
    "rgb8": (3, False),
    "bgr8": (3, True),
    "rgba8": (4, False),
    "bgra8": (4, True),
    "8UC3": (3, False),
}
MONO = ("mono8", "8UC1")
DEPTH = {"16UC1": (np.uint16, 1e-3), "mono16": (np.uint16, 1e-3), "32FC1": (np.float32, 1.0)}


def _rows(msg: Any, channels: int, itemsize: int, where: str) -> NDArray[np.uint8]:
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if h <= 0 or w <= 0:
        raise MtsError(f"{where}: image has size {w}x{h}")
    if step < w * channels * itemsize or data.size != h * step:
        raise MtsError(
            f"{where}: image data length {data.size} does not match height x step "
            f"= {h} x {step} (width {w}, {msg.encoding})"
        )
    return data.reshape(h, step)[:, : w * channels * itemsize]


def rotate(img: NDArray[Any], degrees: int) -> NDArray[Any]:
    """Rotate by 0/90/180/270 degrees counter-clockwise (a view, no copy)."""
    if degrees == 180:
        return img[::-1, ::-1]
    return np.rot90(img, degrees // 90) if degrees else img


_TO_RGB = {
    (1, False): cv2.COLOR_GRAY2RGB,
    (3, True): cv2.COLOR_BGR2RGB,
    (4, False): cv2.COLOR_RGBA2RGB,
    (4, True): cv2.COLOR_BGRA2RGB,
}
_CV_ROTATE = {90: cv2.ROTATE_90_COUNTERCLOCKWISE, 180: cv2.ROTATE_180, 270: cv2.ROTATE_90_CLOCKWISE}


def raw_rgb(
    msg: Any, bgr_encodings: tuple[str, ...], where: str, degrees: int = 0
) -> NDArray[np.uint8]:
    """A raw sensor_msgs/Image as RGB HxWx3, rotated ``degrees`` counter-clockwise.

    rgb8 without rotation is a view of the message buffer; anything else needs one
    conversion, done by OpenCV into a contiguous array (which every segmenter needs)."""
    enc = str(msg.encoding)
    h, w = int(msg.height), int(msg.width)
    if enc in MONO:
        channels, bgr = 1, False
    elif enc in COLOUR:
        channels, bgr = COLOUR[enc]
        bgr = bgr or enc in bgr_encodings
    elif enc in DEPTH:
        raise MtsError(f"{where}: encoding {enc} is depth, not a colour image")
    else:
        raise MtsError(f"{where}: unknown image encoding {enc!r}")
    img = _rows(msg, channels, 1, where).reshape(h, w, channels)
    code = _TO_RGB.get((channels, bgr))
    if code is None and not degrees:
        return img
    if code == cv2.COLOR_BGR2RGB and degrees == 180 and img.flags.c_contiguous:
        # reversing the whole byte buffer rotates by 180 degrees and turns BGR into RGB
        return cv2.flip(img.reshape(1, -1), 1).reshape(h, w, 3)
    out = cv2.cvtColor(img, code) if code is not None else img
    return cv2.rotate(out, _CV_ROTATE[degrees]) if degrees else np.ascontiguousarray(out)


def compressed_rgb(msg: Any, where: str) -> tuple[NDArray[np.uint8], bytes, str]:
    """A sensor_msgs/CompressedImage decoded to RGB, with its bytes and format kept."""
    data = np.asarray(msg.data, dtype=np.uint8)
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if bgr is None:
        raise MtsError(
            f"{where}: CompressedImage ({msg.format!r}, {data.size} bytes) is not a decodable image"
        )
    fmt = "png" if "png" in str(msg.format).lower() else "jpeg"
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), data.tobytes(), fmt


def depth_m(msg: Any, where: str) -> NDArray[np.float32]:
    """A depth image (16UC1 millimetres or 32FC1 metres) in float32 metres."""
    enc = str(msg.encoding)
    if enc not in DEPTH:
        raise MtsError(f"{where}: depth encoding must be 16UC1 or 32FC1, got {enc!r}")
    dtype, scale = DEPTH[enc]
    rows = _rows(msg, 1, np.dtype(dtype).itemsize, where)
    order = ">" if int(msg.is_bigendian) else "<"
    d = np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder(order))
    return d.reshape(int(msg.height), int(msg.width)).astype(np.float32) * np.float32(scale)


def label_image(msg: Any, where: str) -> NDArray[np.uint8]:
    """A ground-truth label image (mono8 / 8UC1) as uint8 HxW."""
    if str(msg.encoding) not in MONO:
        raise MtsError(f"{where}: label image must be mono8, got {msg.encoding!r}")
    return _rows(msg, 1, 1, where).reshape(int(msg.height), int(msg.width))
