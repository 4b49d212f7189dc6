"""``mask-moments``: the direction of grad f from the reference camera's segmentation alone.

Features of one view (its mask's zeroth and first moments): u, v = the centroid's offset
from the image centre in half-widths (-1..1; 0 when nothing is seen), s = sqrt(p), and
phi = [1, u, v, s, u s, v s, p]. Each target (the unit gradient direction x, y, z in the
array frame, and the centring step's pitch and roll) is linear in phi; the coefficients are
fitted by least squares (``fit``) on an ``mts-eval export`` folder, and the direction is
the fitted vector scaled to length 1.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mts_eval.errors import MtsError
from mts_eval.estimators import Estimate, unit
from mts_eval.fileio import atomic_write_text
from mts_eval.segment import get_segmenter
from mts_eval.segment.base import Segmentation

FEATURES = ("1", "u", "v", "sqrt_p", "u_sqrt_p", "v_sqrt_p", "p")
TARGETS = ("grad_dir_x", "grad_dir_y", "grad_dir_z", "d_pitch", "d_roll")


def features(seg: Segmentation, shape: tuple[int, ...]) -> NDArray[np.float64]:
    """phi of one view (see the module's docstring) from its segmentation."""
    h, w = shape[:2]
    c = seg.centroid
    u, v = (0.0, 0.0) if c is None else ((c[0] - w / 2) / (w / 2), (c[1] - h / 2) / (h / 2))
    s = math.sqrt(max(seg.p, 0.0))
    return np.array([1.0, u, v, s, u * s, v * s, seg.p])


@dataclass(frozen=True)
class MomentsModel:
    """Coefficients (features x targets), the segmenter the features come from, and how
    the model was fitted (examples, median angle to the array's direction per split)."""

    segmenter: str
    coef: NDArray[np.float64]  # (len(FEATURES), len(TARGETS))
    fit: dict[str, Any]

    def predict(self, phi: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(phi, dtype=np.float64) @ self.coef

    def to_toml(self) -> str:
        from mts_eval.fileio import to_toml

        doc = {
            "segmenter": self.segmenter,
            "features": list(FEATURES),
            "coef": {t: self.coef[:, j].tolist() for j, t in enumerate(TARGETS)},
            "fit": dict(self.fit),
        }
        head = "# mask-moments model, written by mts-eval estimator fit; [coef]: per target,\n"
        return head + "# one coefficient per feature\n" + to_toml(doc, "mask-moments model")

    def save(self, path: Path, force: bool = False) -> None:
        atomic_write_text(path, self.to_toml(), force)

    @classmethod
    def load(cls, path: Path) -> MomentsModel:
        try:
            doc = tomllib.loads(Path(path).read_text())
            coef = np.array([doc["coef"][t] for t in TARGETS], dtype=np.float64).T
            if tuple(doc["features"]) != FEATURES or coef.shape != (len(FEATURES), len(TARGETS)):
                raise ValueError("features or coefficients of another shape")
            if not np.all(np.isfinite(coef)):  # every estimate would be NaN, unsaid
                raise ValueError("a coefficient is NaN or infinite")
            return cls(str(doc["segmenter"]), coef, dict(doc.get("fit", {})))
        except FileNotFoundError:
            raise MtsError(f"{path}: no such mask-moments model") from None
        except (OSError, KeyError, TypeError, ValueError, tomllib.TOMLDecodeError) as err:
            raise MtsError(f"{path}: not a mask-moments model ({err})") from None


class MaskMoments:
    """The ``mask-moments:model=FILE`` estimator."""

    def __init__(self, spec: str = "mask-moments", model: str | None = None) -> None:
        if model is None:
            raise MtsError(f"{spec}: give model=FILE (written by mts-eval estimator fit)")
        self.spec, self.model = spec, MomentsModel.load(Path(model))
        self.segmenter = get_segmenter(self.model.segmenter)

    def estimate(self, rgb: NDArray[np.uint8]) -> Estimate:
        y = self.model.predict(features(self.segmenter.segment(rgb), rgb.shape))
        return Estimate(unit(y[:3]), float(y[3]), float(y[4]))


def _decode(png: bytes) -> NDArray[np.uint8]:
    import cv2

    bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise MtsError("an example's image is not a PNG")
    return np.ascontiguousarray(bgr[..., ::-1])


def read_split(folder: Path, split: str) -> Any:
    """data/<split>.parquet of an export folder as a DataFrame (None when absent)."""
    import pandas as pd

    path = Path(folder) / "data" / f"{split}.parquet"
    if not path.is_file():
        return None
    try:
        return pd.read_parquet(path)
    except Exception as err:  # noqa: BLE001 - pyarrow fails in several ways on a damaged file
        raise MtsError(f"{path}: not a readable Parquet file ({type(err).__name__})") from None


def design(table: Any, segmenter: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """phi of every example (segmented with ``segmenter``) and its targets; examples
    without a gradient direction (a zero gradient) are left out. Pitch and roll stay NaN
    where the export has none (no target in the reference image): not known, not 0."""
    seg = get_segmenter(segmenter)
    keep = table[list(TARGETS[:3])].notna().all(axis=1).to_numpy()
    rows = table[keep]
    phis = []
    for image in rows["image"]:
        png = image["bytes"] if isinstance(image, dict) else image
        rgb = _decode(bytes(png))
        phis.append(features(seg.segment(rgb), rgb.shape))
    y = rows[list(TARGETS)].to_numpy(dtype=np.float64)
    return np.array(phis).reshape(-1, len(FEATURES)), y


def least_squares(
    phi: NDArray[np.float64], y: NDArray[np.float64], where: str
) -> NDArray[np.float64]:
    """The coefficients of each target on phi, each by least squares over the examples
    where that target is known (finite); MtsError where fewer than the coefficients are."""
    coef = np.empty((phi.shape[1], y.shape[1]))
    for j, name in enumerate(TARGETS):
        known = np.isfinite(y[:, j])
        if known.sum() < phi.shape[1]:
            raise MtsError(
                f"{where}: {int(known.sum())} training example(s) with a known {name}; at "
                f"least {phi.shape[1]} are needed for {phi.shape[1]} coefficients"
            )
        coef[:, j] = np.linalg.lstsq(phi[known], y[known, j], rcond=None)[0]
    return coef


def median_angle_deg(
    model: MomentsModel, phi: NDArray[np.float64], y: NDArray[np.float64]
) -> float:
    """Median angle between the predicted and the array's unit directions."""
    if not len(phi):
        return math.nan
    pred = model.predict(phi)[:, :3]
    cos = np.sum(pred * y[:, :3], axis=1) / np.maximum(np.linalg.norm(pred, axis=1), 1e-300)
    return float(np.median(np.degrees(np.arccos(np.clip(cos, -1, 1)))))


def fit(folder: Path, segmenter: str = "rotated-hsv-gaussian") -> MomentsModel:
    """Least squares of the targets on phi over the export's train split; the median
    angle to the array's direction on every split present."""
    train = read_split(folder, "train")
    if train is None or not len(train):
        raise MtsError(f"{folder}: no data/train.parquet (write one with mts-eval export)")
    missing = [c for c in ("image", *TARGETS) if c not in train.columns]
    if missing:
        raise MtsError(f"{folder}/data/train.parquet: no column(s) {missing}")
    phi, y = design(train, segmenter)
    coef = least_squares(phi, y, str(folder))
    model = MomentsModel(segmenter, coef, {})
    stats: dict[str, Any] = {"export": str(Path(folder).resolve()), "n_train": len(phi)}
    stats["n_train_pitch_roll"] = int(np.isfinite(y[:, 3:]).all(axis=1).sum())
    stats["median_angle_train_deg"] = median_angle_deg(model, phi, y)
    for split in ("val", "test"):
        part = read_split(folder, split)
        if part is not None and len(part):
            p_phi, p_y = design(part, segmenter)
            stats[f"n_{split}"] = len(p_phi)
            stats[f"median_angle_{split}_deg"] = median_angle_deg(model, p_phi, p_y)
    return MomentsModel(segmenter, coef, stats)
