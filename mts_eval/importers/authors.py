"""The authors' own trial files (2018-2019): MATLAB ``.mat`` and Python 2 ``.pickle``.

Fields read (rig-harvey-2019.md): ``count``, ``ref_pixel_size`` (per step, measured before
the move), ``gradient``, ``pose_deltas``, ``ee_pose`` (xyz + quaternion x,y,z,w, or xyz +
Euler angles a,b,c applied as Rx(a) Ry(b) Rz(c) in simulation), ``images`` (9 x steps,
BGR), ``end_image`` (the reference view after the last move), ``weights`` and the
condition fields ``angle``, ``radius``, ``capsicum_position``, ``occlusion_position``,
``occlusion_angle``. The files carry no times: step k is stamped k seconds.

The V-REP generation keeps no per-step images, only ``start_end_images`` (the reference
camera's view before the first and after the last move, read as BGR like ``images``):
step 0 carries the start image, and the end image is a last step of its own (3DMTS) or
the second of the naive file's two entries. The steps between carry only logged values,
so replay takes their p_ref and gradient from the log (and says so).
Without a manifest's method, a file whose name says ``naive`` is a naive trial; any other
is 3DMTS, and the trial's notes say that this was assumed.
Unpickling runs code, so ``.pickle`` files are read only when the caller trusts them.
"""

from __future__ import annotations

import pickle
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mts_eval.errors import MtsError, UntrustedPickleError
from mts_eval.geometry import get_geometry
from mts_eval.importers.base import TrialSource
from mts_eval.layout.rig import RigProfile
from mts_eval.model import CameraImage, LoggedValues, Step
from mts_eval.parallel import ProcessDiedError, in_own_process
from mts_eval.transforms import quat_to_matrix

# How the authors' V-REP experiment ran (docs/authors-experiment.md); its files do not say.
VREP_LOOP = {"eps": 1.5, "p_max": 0.4, "k_max": 125, "queue_init": 1e5, "final_move": True}
CONDITION_FIELDS = (
    "angle",
    "radius",
    "occlusion_angle",
    "capsicum_position",
    "occlusion_position",
    "trial",
)


def _loadmat(path: str) -> dict[str, Any]:
    """The variables of a .mat file (scipy.io.loadmat, which reads data and runs no code)."""
    from scipy.io import loadmat

    return {k: v for k, v in loadmat(path, squeeze_me=True).items() if not k.startswith("__")}


def _loadmat_isolated(path: Path) -> dict[str, Any]:
    """``_loadmat`` in a process of its own: scipy's reader crashes the process (SIGSEGV)
    on some corrupt files, which must be one error line, not the end of a batch."""
    try:
        return dict(in_own_process(_loadmat, str(path)))
    except ProcessDiedError as err:
        raise MtsError(
            f"{path}: not a readable .mat file: scipy's reader crashed on it "
            f"(exit code {err.exitcode}); the file is corrupt"
        ) from None
    except Exception as err:  # noqa: BLE001 - any reader failure is one line
        raise MtsError(f"{path}: not a readable .mat file: {type(err).__name__}: {err}") from None


def _load(path: Path, trust_pickle: bool) -> dict[str, Any]:
    if path.suffix == ".mat":
        return _loadmat_isolated(path)
    if not trust_pickle:
        raise UntrustedPickleError(path)
    try:
        with path.open("rb") as fh:
            doc = pickle.load(fh, encoding="latin1")
    except Exception as err:  # noqa: BLE001 - any unpickling failure is one clear line
        raise MtsError(f"{path}: not a readable pickle: {type(err).__name__}: {err}") from None
    if not isinstance(doc, dict):
        raise MtsError(f"{path}: expected a dict of trial fields, got {type(doc).__name__}")
    return doc


def _pose(row: NDArray[np.float64], where: str) -> NDArray[np.float64]:
    T = np.eye(4)
    T[:3, 3] = row[:3]
    if row.size >= 7:
        if not np.linalg.norm(row[3:7]) > 0:
            raise MtsError(f"{where}: ee_pose quaternion {row[3:7].tolist()} has no length")
        T[:3, :3] = quat_to_matrix(*row[3:7])
    elif row.size == 6:
        a, b, c = row[3:6]
        rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
        ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
        rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
        T[:3, :3] = rx @ ry @ rz
    else:
        raise MtsError(f"{where}: ee_pose rows must hold 6 or 7 values, got {row.size}")
    return T


def _bgr_to_rgb(img: Any, where: str) -> NDArray[np.uint8]:
    a = np.asarray(img)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
        raise MtsError(f"{where}: image must be uint8 HxWx3, got {a.dtype} {a.shape}")
    return a[..., ::-1]


class AuthorsTrial(TrialSource):
    """An authors' trial file with the same face as RecordingTrial."""

    def __init__(
        self,
        path: str | Path,
        rig: RigProfile,
        overrides: dict[str, Any] | None = None,
        trust_pickle: bool = False,
    ) -> None:
        self.path, self.rig, self.rig_name = Path(path), rig, rig.name
        self.doc = _load(self.path, trust_pickle)
        over = overrides or {}
        self.geometry = get_geometry(rig.geometry)
        self.trial_id = str(over.get("trial_id") or self.path.stem)
        self.notes: list[str] = []
        self.assumed: dict[str, Any] = {}
        if "method" in over:
            self.method = str(over["method"])
        else:
            self.method = "naive" if "naive" in self.path.stem.lower() else "3dmts"
            self.notes.append(f"method {self.method} assumed from the file name (no manifest)")
            self.assumed["method"] = self.method
        cond = {k: _plain(self.doc[k]) for k in CONDITION_FIELDS if k in self.doc}
        if "trial" in cond:  # the file's own trial number, beside the trial id
            cond["authors_trial"] = cond.pop("trial")
        if "weights" in self.doc:
            w = self._field("weights")
            cond.update(dict(zip(("w1", "w2"), map(float, w[:2]), strict=False)))
        self.condition = {**cond, **over.get("condition", {})}
        self.meta = {
            "trial_id": self.trial_id,
            "method": self.method,
            "condition": self.condition,
            "notes": self.notes,
            "assumed": self.assumed,
        }
        if "start_end_images" in self.doc:
            self.meta["params"] = VREP_LOOP
            self.notes.append(
                "V-REP layout: the authors' loop assumed ("
                + ", ".join(f"{k} {v}" for k, v in VREP_LOOP.items())
                + ")"
            )
        self.report = None

    def _field(self, name: str, cols: tuple[int, ...] = ()) -> NDArray[np.float64]:
        """Field ``name`` as floats: a vector, or with ``cols`` (the row lengths allowed)
        a matrix of one row per step; a malformed field is one line naming it."""
        if name not in self.doc:
            raise MtsError(f"{self.path}: field {name!r} missing")
        try:
            a = np.asarray(self.doc[name], dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise MtsError(f"{self.path}: field {name!r} is not numeric: {err}") from None
        if not cols:
            return np.atleast_1d(a)
        a = np.atleast_2d(a)
        if a.ndim != 2 or a.shape[1] not in cols:
            raise MtsError(
                f"{self.path}: field {name!r} must have rows of {' or '.join(map(str, cols))} "
                f"values, got shape {a.shape}"
            )
        return a

    def steps(self) -> Iterator[Step]:
        p_ref = self._field("ref_pixel_size")
        if p_ref.ndim != 1 or not p_ref.size:
            raise MtsError(
                f"{self.path}: field 'ref_pixel_size' must hold one value per step, got "
                f"shape {p_ref.shape}"
            )
        n = p_ref.size
        poses = self._field("ee_pose", cols=(6, 7))
        none = np.full((n, 3), np.nan)
        grads = self._field("gradient", cols=(3,)) if "gradient" in self.doc else none
        deltas = self._field("pose_deltas", cols=(3, 6)) if "pose_deltas" in self.doc else none
        images = self.doc.get("images")
        if images is not None and not _holds_images(images, self.geometry.n_cameras, n):
            shape = getattr(images, "shape", type(images).__name__)
            raise MtsError(
                f"{self.path}: field 'images' must hold {self.geometry.n_cameras} cameras x "
                f"{n} steps of images, got {shape}"
            )
        start, end = self._start_end(n)
        if poses.shape[0] < n:
            raise MtsError(f"{self.path}: ee_pose has {poses.shape[0]} rows for {n} steps")
        ref = self.geometry.ref_index
        for k in range(n):
            where = f"{self.path}: step {k}"
            if not np.all(np.isfinite(poses[k])):
                raise MtsError(f"{where}: ee_pose contains NaN")
            cams: tuple[CameraImage, ...] = ()
            if images is not None:
                cams = tuple(
                    CameraImage(i, _bgr_to_rgb(images[i][k], where), k * 10**9)
                    for i in range(len(images))
                )
            elif k in (0, n - 1) and start is not None:
                img = start if k == 0 else end if self.method == "naive" else None
                if img is not None:
                    cams = (CameraImage(ref, img, k * 10**9),)
            lv = LoggedValues(
                p_ref=float(p_ref[k]),
                gradient=grads[k][:3] if k < len(grads) else None,
                pose_delta=deltas[k][:3] if k < len(deltas) else None,
            )
            yield Step(k, k * 10**9, cams, _pose(poses[k], where), logged=lv)
        if "end_image" in self.doc:
            end = _bgr_to_rgb(self.doc["end_image"], f"{self.path}: end_image")
        if end is not None and (self.method != "naive" or start is None):
            last = poses[n] if poses.shape[0] > n else poses[n - 1]
            yield Step(
                n,
                n * 10**9,
                (CameraImage(ref, end, n * 10**9),),
                _pose(last, f"{self.path}: step {n}"),
            )

    def _start_end(self, n: int) -> tuple[NDArray[np.uint8] | None, NDArray[np.uint8] | None]:
        """The V-REP files' ``start_end_images`` (two reference views), or (None, None)."""
        if "start_end_images" not in self.doc:
            return None, None
        pair = self.doc["start_end_images"]
        if len(pair) != 2:
            raise MtsError(f"{self.path}: start_end_images holds {len(pair)} images, not 2")
        if self.method == "naive" and n != 2:
            raise MtsError(f"{self.path}: a naive file holds 2 entries (start, end), not {n}")
        where = f"{self.path}: start_end_images"
        return _bgr_to_rgb(pair[0], where), _bgr_to_rgb(pair[1], where)


def _holds_images(images: Any, n_cameras: int, n_steps: int) -> bool:
    try:
        return len(images) == n_cameras and all(len(row) >= n_steps for row in images)
    except TypeError:
        return False


def _plain(v: Any) -> Any:
    a = np.asarray(v)
    return a.item() if a.size == 1 else a.tolist()
