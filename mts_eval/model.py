"""The data model every layer after the importers sees: Trial made of Steps.

Conventions: images are RGB uint8 HxWx3 whatever the recording held; depth is float32
metres; times are int nanoseconds; lengths metres, angles radians. Arrays stored here are
made read-only so that a frozen dataclass is frozen all the way down.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from itertools import pairwise
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from mts_eval.errors import MtsError

Method = Literal["3dmts", "naive", "single-view"]
# single-view: the 3DMTS loop on one camera, its direction from a single-view estimator
METHODS: tuple[str, ...] = ("3dmts", "naive", "single-view")

# Label values of ground-truth label images (the simulator writes these).
LABEL_BACKGROUND = 0
LABEL_TARGET = 1
LABEL_OCCLUDER = 2
LABEL_STEM = 3


def _frozen(a: NDArray[Any]) -> NDArray[Any]:
    """A read-only view of ``a`` (no copy)."""
    v = a.view()
    v.setflags(write=False)
    return v


@dataclass(frozen=True)
class CameraImage:
    """One camera's image of one capture.

    ``encoded`` keeps the recording's compressed bytes (e.g. JPEG) when it had them, so
    viewers can pass them through without re-encoding.
    """

    index: int
    rgb: NDArray[np.uint8]
    t_ns: int
    depth: NDArray[np.float32] | None = None
    encoded: bytes | None = None
    encoded_format: str | None = None

    def __post_init__(self) -> None:
        rgb = self.rgb
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise MtsError(
                f"camera {self.index}: image must be RGB uint8 HxWx3, got {rgb.dtype} {rgb.shape}"
            )
        object.__setattr__(self, "rgb", _frozen(rgb))
        if self.depth is not None:
            if self.depth.shape != rgb.shape[:2]:
                raise MtsError(
                    f"camera {self.index}: depth {self.depth.shape} does not match "
                    f"image {rgb.shape[:2]}"
                )
            object.__setattr__(self, "depth", _frozen(self.depth.astype(np.float32, copy=False)))

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return int(self.rgb.shape[1]), int(self.rgb.shape[0])


@dataclass(frozen=True)
class LoggedValues:
    """What the controller itself recorded at a step (all optional).

    ``pixel_sizes`` are the (possibly filtered) p_i, ``gradient`` the gradient it used,
    ``pose_delta`` the translation it commanded (metres, reference-camera frame).
    """

    pixel_sizes: NDArray[np.float64] | None = None
    pixel_sizes_unfiltered: NDArray[np.float64] | None = None
    p_ref: float | None = None
    centre_x: NDArray[np.float64] | None = None
    centre_y: NDArray[np.float64] | None = None
    gradient: NDArray[np.float64] | None = None
    pose_delta: NDArray[np.float64] | None = None
    manipulability: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        for name in (
            "pixel_sizes",
            "pixel_sizes_unfiltered",
            "centre_x",
            "centre_y",
            "gradient",
            "pose_delta",
            "manipulability",
        ):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, _frozen(np.asarray(value, dtype=np.float64)))


@dataclass(frozen=True)
class TrueGradient:
    """The true gradient of p at a step (simulation): central differences of the
    ground-truth p as the reference camera is displaced by +-h along its own x, y, z axes,
    in the reference-camera frame (the frame of grad_f, eq. 8), per metre. Computed at two
    step sizes, ``h`` and ``h_fine``, so that their disagreement is the trial's own noise
    floor."""

    h: float
    grad_p: NDArray[np.float64]
    h_fine: float
    grad_p_fine: NDArray[np.float64]

    def __post_init__(self) -> None:
        for name in ("grad_p", "grad_p_fine"):
            g = np.asarray(getattr(self, name), dtype=np.float64)
            if g.shape != (3,) or not np.all(np.isfinite(g)):
                raise MtsError(f"true gradient {name} must be 3 finite values, got {g.tolist()}")
            object.__setattr__(self, name, _frozen(g))
        if not (self.h > 0 and self.h_fine > 0):
            raise MtsError(f"true gradient step sizes must be > 0, got {self.h}, {self.h_fine}")


@dataclass(frozen=True)
class GroundTruth:
    """What is known for certain about a step: per-camera label images, the scene and
    (simulation) the true gradient of p.

    ``labels`` maps camera index to a uint8 HxW image of LABEL_* values.
    """

    labels: Mapping[int, NDArray[np.uint8]] = field(default_factory=dict)
    scene: Mapping[str, Any] | None = None
    true_gradient: TrueGradient | None = None

    def __post_init__(self) -> None:
        labels = {}
        for i, lab in self.labels.items():
            if lab.dtype != np.uint8 or lab.ndim != 2:
                raise MtsError(f"camera {i}: label image must be uint8 HxW, got {lab.dtype}")
            labels[int(i)] = _frozen(lab)
        object.__setattr__(self, "labels", labels)


@dataclass(frozen=True)
class Step:
    """One array capture: the n images taken at one end-effector pose.

    ``ee_pose`` is the 4x4 pose of the reference camera (end effector) in the base frame.
    """

    index: int
    t_ns: int
    images: tuple[CameraImage, ...]
    ee_pose: NDArray[np.float64]
    joint_names: tuple[str, ...] = ()
    joint_positions: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    logged: LoggedValues | None = None
    ground_truth: GroundTruth | None = None

    def __post_init__(self) -> None:
        pose = np.asarray(self.ee_pose, dtype=np.float64)
        if pose.shape != (4, 4):
            raise MtsError(f"step {self.index}: end-effector pose must be 4x4, got {pose.shape}")
        if not np.isfinite(pose).all():
            raise MtsError(f"step {self.index}: end-effector pose contains NaN or inf")
        object.__setattr__(self, "ee_pose", _frozen(pose))
        q = np.asarray(self.joint_positions, dtype=np.float64)
        if q.shape != (len(self.joint_names),):
            raise MtsError(
                f"step {self.index}: {len(self.joint_names)} joint names but "
                f"{q.size} joint positions"
            )
        if not np.isfinite(q).all():
            raise MtsError(f"step {self.index}: joint positions contain NaN or inf")
        object.__setattr__(self, "joint_positions", _frozen(q))
        indices = [im.index for im in self.images]
        if len(set(indices)) != len(indices):
            raise MtsError(f"step {self.index}: camera indices repeat: {indices}")

    def image(self, index: int) -> CameraImage:
        """The image of camera ``index``; MtsError if this capture lacks it."""
        for im in self.images:
            if im.index == index:
                return im
        raise MtsError(f"step {self.index}: no image from camera {index}")

    @property
    def position(self) -> NDArray[np.float64]:
        """Translation x_k of the end effector in the base frame (metres)."""
        return self.ee_pose[:3, 3]


@dataclass(frozen=True)
class Trial:
    """One run of one method from a start pose until it stopped."""

    trial_id: str
    method: Method
    steps: tuple[Step, ...]
    condition: Mapping[str, Any] = field(default_factory=dict)
    source: str = ""
    rig: str = ""

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise MtsError(
                f"trial {self.trial_id}: method must be one of {METHODS}, got {self.method!r}"
            )
        times = [s.t_ns for s in self.steps]
        if any(b < a for a, b in pairwise(times)):
            raise MtsError(f"trial {self.trial_id}: step times are not in order")
        object.__setattr__(self, "condition", dict(self.condition))

    def __len__(self) -> int:
        return len(self.steps)


def _cross(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """a x b of two 3-vectors: np.cross's products and differences, without its cost
    (50 us a call, a quarter of packing a scene for each rendered view)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def leaf_frame(
    occ: Mapping[str, Any],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Unit normal and in-plane axes (major, minor) of a scene's leaf occluder, its
    rotation theta applied (scene descriptions: see mts_eval.sim.scene)."""
    n = np.asarray(occ["normal"], float)
    n /= np.linalg.norm(n)
    up = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = _cross(up, n)
    e1 /= np.linalg.norm(e1)
    e2 = _cross(n, e1)
    th = math.radians(occ["theta_deg"])
    return n, math.cos(th) * e1 + math.sin(th) * e2, -math.sin(th) * e1 + math.cos(th) * e2
