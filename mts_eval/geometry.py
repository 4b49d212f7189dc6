"""Camera-array geometries: offsets v_i of every camera in the reference-camera frame.

Frame: metres, +z forward along the (parallel) optical axes. Presets are looked up by a
spec (``name:key=value,...``) or read from a TOML file; see ``GEOMETRIES``.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mts_eval.errors import MtsError
from mts_eval.method.gradient import directions
from mts_eval.registry import float_params, number_text, parse_spec
from mts_eval.schema import check_keys, matches

# A direction set with a condition number above this is treated as not spanning 3-D.
MAX_CONDITION = 1e8
MIN_FOV_DEG = 5.0  # a camera of the array sees more: a smaller one is radians
MAX_OFFSET_M = 1.0  # no camera of an array on an arm lies further from the reference


OFFSET_TOLERANCE_MM = 1.0  # a camera this far from where a recording's tf puts it: said


def focal_lengths(image_size: tuple[int, int], fov_deg: tuple[float, float]) -> tuple[float, float]:
    """Pinhole focal lengths (fx, fy) in pixels of an image ``image_size`` = (w, h) whose
    full fields of view are ``fov_deg`` = (x, y): f = (size / 2) / tan(fov / 2)."""
    (w, h), (fov_x, fov_y) = image_size, fov_deg
    return (w / 2) / math.tan(math.radians(fov_x) / 2), (h / 2) / math.tan(math.radians(fov_y) / 2)


@dataclass(frozen=True)
class ArrayGeometry:
    """Offsets (n x 3, metres), the reference camera's index, image size and FOV."""

    name: str
    offsets: NDArray[np.float64]
    ref_index: int
    image_size: tuple[int, int] = (224, 224)
    fov_deg: tuple[float, float] = (62.2, 48.8)
    params: dict[str, float] = field(default_factory=dict)
    cameras: tuple[int, ...] | None = None  # the subset whose differences are used; None: all
    subset: str = ""  # the subset as given ("plus", "1,3,4,5,7"), for the spec
    planar: bool = False  # a subset spanning 2-D: the least-squares gradient in its plane

    @property
    def focal_px(self) -> tuple[float, float]:
        """Each camera's focal lengths (fx, fy) in pixels (``focal_lengths``)."""
        return focal_lengths(self.image_size, self.fov_deg)

    def __post_init__(self) -> None:
        v = np.array(self.offsets, dtype=np.float64)
        where = f"geometry {self.name!r}" + (f" with cameras={self.subset}" if self.subset else "")
        if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 4:
            raise MtsError(f"{where}: offsets must be n x 3 with n >= 4, got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise MtsError(f"{where}: offsets contain NaN or inf")
        if not 0 <= self.ref_index < v.shape[0]:
            raise MtsError(f"{where}: reference index {self.ref_index} is not a camera")
        if np.any(v[self.ref_index] != 0):
            raise MtsError(f"{where}: the reference camera's offset must be (0, 0, 0)")
        norms = np.linalg.norm(v, axis=1)
        coincident = [i for i in range(len(v)) if i != self.ref_index and norms[i] == 0]
        if coincident:
            raise MtsError(f"{where}: camera(s) {coincident} sit on the reference camera")
        if norms.max() > MAX_OFFSET_M:  # offsets in millimetres scale |grad f| by 1/1000
            raise MtsError(
                f"{where}: camera {int(norms.argmax())} lies {norms.max():g} m from the "
                f"reference; offsets are metres (an array on an arm spans centimetres; "
                f"{MAX_OFFSET_M:g} m at most): are they millimetres?"
            )
        v.setflags(write=False)
        object.__setattr__(self, "offsets", v)
        if self.cameras is not None:
            bad = [i for i in self.cameras if not 0 <= i < len(v)]
            if bad or self.ref_index not in self.cameras or len(self.cameras) < 2:
                raise MtsError(
                    f"{where}: camera subset {self.subset!r} must hold the reference camera "
                    f"{self.ref_index} and others among 0..{len(v) - 1}"
                )
        sv = np.linalg.svd(self.U, compute_uv=False)
        rank = int(np.sum(sv > sv[0] / MAX_CONDITION))
        if rank < 3 and not (self.planar and rank == 2):
            subset = rank == 2 and self.cameras is not None
            hint = " (cameras=...,planar=true: the gradient in their plane)" if subset else ""
            raise MtsError(
                f"{where}: camera directions span only {rank}-D; the gradient needs 3-D{hint}"
            )

    @property
    def spec(self) -> str:
        """The geometry as a spec string (``sphere:r=0.06,polar=30``, a file's name; with a
        subset ``harvey-2019:cameras=plus``)."""
        items = [f"{k}={number_text(v)}" for k, v in self.params.items()]
        items += [f"cameras={self.subset}"] if self.cameras is not None else []
        items += ["planar=true"] if self.planar else []
        return f"{self.name}:{','.join(items)}" if items else self.name

    def full(self) -> ArrayGeometry:
        """The whole array (no camera subset)."""
        return replace(self, cameras=None, subset="", planar=False)

    @property
    def used(self) -> tuple[int, ...]:
        """The cameras whose p the gradient uses (reference included)."""
        return tuple(range(self.n_cameras)) if self.cameras is None else self.cameras

    @property
    def n_cameras(self) -> int:
        return int(self.offsets.shape[0])

    @property
    def U(self) -> NDArray[np.float64]:
        """Unit directions of the non-reference cameras (rows), eq. 7."""
        return directions(self.offsets, self.ref_index, self.cameras)[0]

    @property
    def h(self) -> NDArray[np.float64]:
        """Finite-difference steps ``h_i = |v_i|`` of the non-reference cameras."""
        return directions(self.offsets, self.ref_index, self.cameras)[1]

    @property
    def others(self) -> NDArray[np.intp]:
        """Indices of the non-reference cameras, in the order of ``U`` and ``h``."""
        return directions(self.offsets, self.ref_index, self.cameras)[2]

    @property
    def condition_number(self) -> float:
        """cond(U): how well the directions pin down a 3-D gradient (1 is ideal)."""
        return float(np.linalg.cond(self.U))

    def offset_errors_mm(self, recorded: dict[int, tuple[float, float, float]]) -> dict[int, float]:
        """For each camera the gradient uses that ``recorded`` places (a recording's tf):
        how far (mm) it is from this array's offset. Beyond OFFSET_TOLERANCE_MM the
        gradient is computed for positions where the images were not taken."""
        used = [i for i in self.used if i in recorded]
        err = np.asarray([recorded[i] for i in used]).reshape(-1, 3) - self.offsets[used]
        return dict(zip(used, (1000 * np.linalg.norm(err, axis=1)).tolist(), strict=True))

    def scaled(self, factor: float) -> ArrayGeometry:
        """The same layout with every offset multiplied by ``factor``."""
        return ArrayGeometry(
            f"{self.name}*{factor:g}",
            self.offsets * factor,
            self.ref_index,
            self.image_size,
            self.fov_deg,
            dict(self.params),
        )

    def to_dict(self) -> dict[str, Any]:
        """Everything ``geometry show --json`` prints."""
        U, _, others = directions(self.offsets, self.ref_index)
        unit = np.zeros_like(self.offsets)
        unit[others] = U
        return {
            "name": self.name,
            "params": self.params,
            "reference_index": self.ref_index,
            "image_size": list(self.image_size),
            "fov_deg": list(self.fov_deg),
            "cameras": [
                {
                    "index": i,
                    "offset": self.offsets[i].tolist(),
                    "unit": unit[i].tolist(),
                    "norm": float(np.linalg.norm(self.offsets[i])),
                }
                for i in range(self.n_cameras)
            ],
            "condition_number": self.condition_number,
            "cameras_used": list(self.used),
            "planar": self.planar,
        }


def _grid_signs() -> list[tuple[int, int]]:
    """Row-major 3x3 grid signs (row, col) in -1..1 for indices 0..8."""
    return [(r, c) for r in (-1, 0, 1) for c in (-1, 0, 1)]


def harvey_2019() -> ArrayGeometry:
    """The real rig (rig-harvey-2019.md): 0.027 m grid, edges at z 0.015, corners 0.030."""
    a, z = 0.027, 0.030
    offsets = [(-r * a, -c * a, z * (abs(r) + abs(c)) / 2) for r, c in _grid_signs()]
    return ArrayGeometry("harvey-2019", np.array(offsets), 4, (224, 224), (62.2, 48.8))


def pyrep_grid(a: float = 0.03, z: float = 0.03) -> ArrayGeometry:
    """PyRep's numbering: 0 = (-a,+a,z), 2 = (+a,+a,z), 6 = (-a,-a,z), 8 = (+a,-a,z);
    edge cameras at z/2. A negative ``a`` would mirror the array (every gradient with it),
    a negative ``z`` put the cameras behind the reference: both are refused."""
    if not (a > 0 and z >= 0):
        raise MtsError(f"pyrep-grid: a must be > 0 and z >= 0 (metres), got a={a:g}, z={z:g}")
    offsets = [(c * a, -r * a, z * (abs(r) + abs(c)) / 2) for r, c in _grid_signs()]
    return ArrayGeometry(
        "pyrep-grid", np.array(offsets), 4, (224, 224), (60.0, 60.0), {"a": a, "z": z}
    )


def sphere(r: float = 0.09, polar: float = 30.0, image: float = 224) -> ArrayGeometry:
    """The paper's simulated arrays (V-REP): 8 cameras on a sphere of radius r about the
    reference camera, at polar angle ``polar`` degrees from the optical axis (+z) and
    azimuths 45 degrees apart in harvey-2019's index order (r in {0.06, 0.09, 0.12});
    square images of ``image`` pixels (the authors' V-REP run: 256). A radius of 0 or
    less, or a polar angle outside 0..90 degrees (the cameras mirrored, or behind the
    reference), is refused; 0 and 90 fail as arrays that do not span 3-D."""
    if not (r > 0 and 0 <= polar <= 90):
        raise MtsError(
            f"sphere: r must be > 0 (metres) and polar in 0..90 degrees, got r={r:g}, "
            f"polar={polar:g}"
        )
    if image != int(image) or not 8 <= image <= 4096:
        raise MtsError(f"sphere: image must be a whole number of pixels in 8..4096, got {image:g}")
    th = math.radians(polar)
    offsets = []
    for row, col in _grid_signs():
        if row == col == 0:
            offsets.append((0.0, 0.0, 0.0))
            continue
        az = math.atan2(-col, -row)
        offsets.append(
            (r * math.sin(th) * math.cos(az), r * math.sin(th) * math.sin(az), r * math.cos(th))
        )
    params = {"r": r, "polar": polar} | ({"image": image} if image != 224 else {})
    return ArrayGeometry(
        "sphere", np.array(offsets), 4, (int(image), int(image)), (60.0, 60.0), params
    )


# name -> (factory, default parameters, one-line description)
GEOMETRIES: dict[str, tuple[Callable[..., ArrayGeometry], dict[str, float], str]] = {
    "harvey-2019": (harvey_2019, {}, "the real Harvey rig, 2019 (reference 4)"),
    "pyrep-grid": (pyrep_grid, {"a": 0.03, "z": 0.03}, "PyRep simulation grid"),
    "sphere": (
        sphere,
        {"r": 0.09, "polar": 30.0, "image": 224},
        "V-REP simulation sphere of radius r, square images",
    ),
}


def from_toml(path: Path) -> ArrayGeometry:
    """Read a geometry file: ``offsets`` (n x 3), ``reference_index``, ``image_size``
    [w, h], ``fov_deg`` [x, y] and an optional ``name`` (``from_definition``)."""
    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise MtsError(f"geometry file {path}: {type(err).__name__}: {err}") from None
    return from_definition({"name": path.stem, **doc}, f"geometry file {path}")


FILE_FIELDS = ("offsets", "reference_index", "image_size", "fov_deg")


def from_definition(doc: dict[str, Any], where: str) -> ArrayGeometry:
    """The array a geometry file's fields define (``definition``). Each of FILE_FIELDS is
    required: the cameras' image size and field of view decide what the simulator renders
    and how replay centres, and a default for them (harvey-2019's, before) went unsaid."""
    check_keys(where, doc, ("name", *FILE_FIELDS))  # a misspelt key is not left unread
    missing = [k for k in FILE_FIELDS if k not in doc]
    if missing:
        raise MtsError(
            f"{where}: no {', '.join(missing)} (a geometry file gives offsets = [[x, y, z], "
            "...] in metres, reference_index, image_size = [w, h] in pixels and fov_deg = "
            "[x, y])"
        )
    ref, size = doc["reference_index"], doc["image_size"]
    if not (matches(ref, int) and matches(size, tuple[int, ...])):  # int() cuts 1.7 to 1
        raise MtsError(
            f"{where}: reference_index and image_size must be whole numbers, got "
            f"{ref!r} and {size!r}"
        )
    try:
        w, h = (int(x) for x in doc["image_size"])
        fov_x, fov_y = (float(x) for x in doc["fov_deg"])
        if not (0 < fov_x < 180 and 0 < fov_y < 180 and w > 0 and h > 0):
            raise MtsError(
                f"{where}: fov_deg must lie in (0, 180) and image_size be > 0, got "
                f"{[fov_x, fov_y]} and {[w, h]}"
            )
        if min(fov_x, fov_y) < MIN_FOV_DEG:  # radians read as degrees: 1.09 for 62.2
            raise MtsError(
                f"{where}: fov_deg {[fov_x, fov_y]} is under {MIN_FOV_DEG:g} degrees: degrees, "
                "not radians (a Pi camera's is [62.2, 48.8])?"
            )
        return ArrayGeometry(
            name=str(doc["name"]),
            offsets=np.array(doc["offsets"], dtype=np.float64),
            ref_index=int(doc["reference_index"]),
            image_size=(w, h),
            fov_deg=(fov_x, fov_y),
        )
    except (KeyError, TypeError, ValueError) as err:
        raise MtsError(f"{where}: {type(err).__name__}: {err}") from None


def definition(g: ArrayGeometry) -> dict[str, Any]:
    """A geometry file's fields for the whole array ``g`` (``from_definition``): what a
    simulated trial records of an array read from a file, so that it does not depend on
    that file, or on the folder a later command runs in."""
    return {
        "name": g.name,
        "reference_index": g.ref_index,
        "offsets": g.offsets.tolist(),
        "image_size": list(g.image_size),
        "fov_deg": list(g.fov_deg),
    }


def geometry_file(spec: str) -> str | None:
    """The .toml file a spec names (before its ``:`` options), else None."""
    head = spec.split(":", 1)[0]
    return head if head.endswith(".toml") else None


def in_folder(spec: str, folder: Path) -> str:
    """``spec`` with the .toml file it names taken relative to ``folder`` (where a rig
    profile names it), unless absolute."""
    file = geometry_file(spec)
    if file is None or Path(file).is_absolute():
        return spec
    return str(folder / file) + spec[len(file) :]


# named camera subsets of a 3 x 3 array numbered row by row with the reference at 4
SUBSETS = {
    "all": (0, 1, 2, 3, 4, 5, 6, 7, 8),
    "plus": (1, 3, 4, 5, 7),
    "corners": (0, 2, 4, 6, 8),
    "row": (3, 4, 5),
    "column": (1, 4, 7),
}
_SUBSET = re.compile(r"(?:^|(?<=[:,]))cameras=([A-Za-z]+|\d+(?:,\d+)*)(?=,|$)")
_PLANAR = re.compile(r"(?:^|(?<=[:,]))planar=(true|false)(?=,|$)")


def _take(pattern: re.Pattern[str], spec: str) -> tuple[str | None, str]:
    """The value of one ``key=value`` of ``spec`` matched by ``pattern``, and the spec
    without it."""
    m = pattern.search(spec)
    if m is None:
        return None, spec
    rest = (spec[: m.start()] + spec[m.end() :]).replace(",,", ",").rstrip(",:")
    return m.group(1), rest.replace(":,", ":")


def with_subset(g: ArrayGeometry, subset: str, planar: bool) -> ArrayGeometry:
    """``g`` using only the cameras ``subset`` names: a name of SUBSETS (for a 3 x 3
    array with the reference at 4) or indices ``1,3,4,5,7``."""
    if subset in SUBSETS:
        if g.n_cameras != 9 or g.ref_index != 4:
            raise MtsError(f"cameras={subset}: named subsets need a 3 x 3 array, reference 4")
        cams = SUBSETS[subset]
    elif subset.replace(",", "").isdigit():
        cams = tuple(sorted({int(i) for i in subset.split(",")}))
    else:
        raise MtsError(f"cameras={subset}: a subset name ({', '.join(SUBSETS)}) or indices")
    if cams == tuple(range(g.n_cameras)) and not planar:
        return replace(g, cameras=None)  # all cameras: the whole array
    return replace(g, cameras=cams, subset=subset, planar=planar)


def get_geometry(
    spec: str, base: ArrayGeometry | None = None, recorded: dict[str, Any] | None = None
) -> ArrayGeometry:
    """A preset by spec (``sphere:r=0.06``) or a ``.toml`` geometry file, with an optional
    camera subset (``harvey-2019:cameras=plus``, ``...:cameras=1,3,4,5,7``, and
    ``planar=true`` for a subset spanning only a plane). A spec of a subset alone
    (``cameras=plus``) applies it to ``base`` (a trial's own array). ``recorded``, a
    file's fields as a trial recorded them (``definition``), stands for the file."""
    subset, rest = _take(_SUBSET, spec)
    planar, rest = _take(_PLANAR, rest)
    if planar is not None and subset is None:
        raise MtsError(f"geometry {spec!r}: planar=true applies to a camera subset (cameras=...)")
    if not rest:
        if base is None:
            raise MtsError(f"geometry {spec!r}: a camera subset of which array?")
        array = base.full()
    elif recorded is not None and rest.endswith(".toml"):
        array = from_definition(recorded, f"geometry {rest} as recorded")
    else:
        array = _get_geometry(rest)
    return array if subset is None else with_subset(array, subset, planar == "true")


def _get_geometry(spec: str) -> ArrayGeometry:
    if spec.endswith(".toml"):
        return from_toml(Path(spec))
    name, params = parse_spec(spec)
    if name not in GEOMETRIES:
        raise MtsError(f"unknown geometry {name!r}; known: {', '.join(GEOMETRIES)} or a .toml file")
    factory, defaults, _ = GEOMETRIES[name]
    return factory(**float_params(spec, params, defaults))
