"""sensor_msgs Image / CompressedImage to the model's arrays (RGB uint8, label images).

Raw colour images are numpy views of the message buffer (channels reversed for BGR, axes
reversed for a rotation); compressed images are decoded, and a mono or depth camera
image is refused. Each failure names the topic and the time (``where``: anything that
formats as that location).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from mts_eval.errors import MtsError
from mts_eval.model import LABEL_BACKGROUND, LABEL_OCCLUDER, LABEL_STEM, LABEL_TARGET

COLOUR = {
    "rgb8": (3, False),
    "bgr8": (3, True),
    "rgba8": (4, False),
    "bgra8": (4, True),
    "8UC3": (3, False),
}
MONO = ("mono8", "8UC1")
DEPTH = ("16UC1", "mono16", "32FC1")


def _rows(msg: Any, channels: int, where: object) -> NDArray[np.uint8]:
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if h <= 0 or w <= 0:
        raise MtsError(f"{where}: image has size {w}x{h}")
    if step < w * channels or data.size != h * step:
        raise MtsError(
            f"{where}: image data length {data.size} does not match height x step "
            f"= {h} x {step} (width {w}, {msg.encoding})"
        )
    if step == w * channels:  # no row padding: the buffer as it is
        return data.reshape(h, step)
    return data.reshape(h, step)[:, : w * channels]


def rotate(img: NDArray[Any], degrees: int) -> NDArray[Any]:
    """Rotate by 0/90/180/270 degrees counter-clockwise (a view, no copy)."""
    if degrees == 180:
        return img[::-1, ::-1]
    return np.rot90(img, degrees // 90) if degrees else img


def raw_rgb(
    msg: Any, bgr_encodings: tuple[str, ...], where: object, degrees: int = 0
) -> NDArray[np.uint8]:
    """A raw sensor_msgs/Image as RGB HxWx3, rotated ``degrees`` counter-clockwise.

    Colour encodings give a numpy view of the message buffer (BGR as reversed channels, a
    rotation as reversed or swapped axes; ``mts_eval.images`` reads such views). A mono
    image is refused: as grey RGB every colour segmenter would score p = 0, silently."""
    enc = str(msg.encoding)
    h, w = int(msg.height), int(msg.width)
    if enc in MONO:
        raise MtsError(
            f"{where}: encoding {enc} is grey: a camera of the array must give colour images "
            f"({', '.join(COLOUR)} or a CompressedImage)"
        )
    if enc in DEPTH:
        raise MtsError(f"{where}: encoding {enc} is depth, not a colour image")
    if enc not in COLOUR:
        raise MtsError(f"{where}: unknown image encoding {enc!r}")
    channels, bgr = COLOUR[enc]
    img = _rows(msg, channels, where).reshape(h, w, channels)
    colour = slice(2, None, -1) if bgr or enc in bgr_encodings else slice(0, 3)
    if degrees == 180:  # the rotation and the channel order in one view
        return img[::-1, ::-1, colour]
    return rotate(img[..., colour], degrees)


def compressed_rgb(msg: Any, where: object) -> tuple[NDArray[np.uint8], bytes, str]:
    """A sensor_msgs/CompressedImage decoded to RGB, with its bytes and format kept."""
    data = np.asarray(msg.data, dtype=np.uint8)
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if bgr is None:
        raise MtsError(
            f"{where}: CompressedImage ({msg.format!r}, {data.size} bytes) is not a decodable image"
        )
    if _grey(bgr):
        raise MtsError(
            f"{where}: CompressedImage ({msg.format!r}) is grey: a camera of the array must "
            "give colour images"
        )
    fmt = "png" if "png" in str(msg.format).lower() else "jpeg"
    return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), np.uint8), data.tobytes(), fmt


def _grey(bgr: NDArray[Any]) -> bool:
    """Whether B = G = R at every pixel of an image that is not of one colour (a mono
    image decoded as colour; one of one colour, a dead camera's, is counted by replay),
    looked at on a sparse grid first, where a colour image shows itself at once."""
    for img in (bgr[::16, ::16], bgr):
        b, g, r = img[..., 0], img[..., 1], img[..., 2]
        if not (np.array_equal(b, g) and np.array_equal(g, r)):
            return False
    return bool(bgr.min() != bgr.max())


def label_image(msg: Any, where: object) -> NDArray[np.uint8]:
    """A ground-truth label image (mono8 / 8UC1) as uint8 HxW, each pixel one of the
    model's labels (0 background, 1 target, 2 occluder, 3 stem): a 0/255 mask would
    hold no target pixel, and every p read from it would be 0."""
    if str(msg.encoding) not in MONO:
        raise MtsError(f"{where}: label image must be mono8, got {msg.encoding!r}")
    labels = _rows(msg, 1, where).reshape(int(msg.height), int(msg.width))
    top = int(labels.max())
    if top > LABEL_STEM:
        raise MtsError(
            f"{where}: label image holds {top}: labels are {LABEL_BACKGROUND} background, "
            f"{LABEL_TARGET} target, {LABEL_OCCLUDER} occluder and {LABEL_STEM} stem "
            "(a 0/255 mask has no target pixel)"
        )
    return labels
