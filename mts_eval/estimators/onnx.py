"""``onnx:model=FILE``: a network trained elsewhere (e.g. a Deep-3DMTS ResNet-18 exported
to ONNX) as an estimator. Needs the ``onnx`` extra (onnxruntime).

The input is the reference image as one NCHW float32 tensor (1, 3, H, W) prepared as the
authors' training script prepared it: channels in ``channels`` order (``bgr`` by default:
their .mat training set, and ``mts-eval export``'s MTSdataset.mat, hold BGR images), scaled
to [0, 1] and, with ``normalise=imagenet`` (the default), standardised by ImageNet's mean
and standard deviation (``normalise=none`` leaves [0, 1]). The first output's first three
numbers are the direction (scaled to length 1); a fourth and fifth, when present, are the
pitch and roll corrections [rad].
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from mts_eval.errors import MtsError
from mts_eval.estimators import Estimate, unit

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)


class OnnxEstimator:
    """The ``onnx:model=FILE,channels=bgr|rgb,normalise=imagenet|none`` estimator."""

    def __init__(
        self,
        spec: str = "onnx",
        model: str | None = None,
        channels: str = "bgr",
        normalise: str = "imagenet",
    ) -> None:
        if model is None:
            raise MtsError(f"{spec}: give model=FILE (an .onnx network)")
        if channels not in ("bgr", "rgb") or normalise not in ("imagenet", "none"):
            raise MtsError(f"{spec}: channels is bgr or rgb, normalise is imagenet or none")
        try:
            import onnxruntime as ort
        except ImportError:
            raise MtsError(
                "onnx estimators need onnxruntime: pip install 'mts-eval[onnx]'"
            ) from None
        if not Path(model).is_file():
            raise MtsError(f"{spec}: no such file {model}")
        try:
            self.session = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
        except Exception as err:  # noqa: BLE001 - onnxruntime fails in its own ways on a bad file
            raise MtsError(f"{model}: not a loadable ONNX model ({type(err).__name__})") from None
        self.spec, self.channels, self.normalise = spec, channels, normalise
        self.input = self.session.get_inputs()[0].name

    def tensor(self, rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
        """The network's input for one RGB image (see the module's docstring)."""
        x = (rgb[..., ::-1] if self.channels == "bgr" else rgb).astype(np.float32) / 255.0
        if self.normalise == "imagenet":
            x = (x - IMAGENET_MEAN) / IMAGENET_STD
        return np.ascontiguousarray(x.transpose(2, 0, 1)[None])

    def estimate(self, rgb: NDArray[np.uint8]) -> Estimate:
        try:
            out = np.asarray(self.session.run(None, {self.input: self.tensor(rgb)})[0])
        except Exception as err:  # noqa: BLE001 - e.g. an input shape the network refuses
            raise MtsError(
                f"{self.spec}: the network failed on a {rgb.shape} image ({err})"
            ) from None
        y = out.reshape(-1).astype(np.float64)
        if y.size not in (3, 5):  # e.g. a classifier's 1000 logits: not a direction
            raise MtsError(f"{self.spec}: the network gives {y.size} numbers, not 3 or 5")
        pitch, roll = (float(y[3]), float(y[4])) if y.size == 5 else (None, None)
        return Estimate(unit(y[:3]), pitch, roll)
