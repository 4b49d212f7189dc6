"""One Rerun recording per trial: the nine views and their segmentations, the array on the
arm, the trajectory, the gradient and commanded step, the scene, and f, p, m, |grad f|.

Timelines: ``step`` (sequence) and ``capture_time`` (the recording's stamps, kept to the
nanosecond as datetime64[ns]). A default blueprint lays the nine camera views out as the
array is physically, beside a 3-D view and time-series plots.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from mts_eval.errors import MtsError
from mts_eval.geometry import ArrayGeometry, focal_lengths
from mts_eval.images import contiguous_rgb
from mts_eval.model import LABEL_OCCLUDER, LABEL_STEM, LABEL_TARGET, Step, leaf_frame
from mts_eval.parallel import Said
from mts_eval.report.outputs import rrd_name
from mts_eval.segment import Segmenter
from mts_eval.transforms import matrix_to_quat

CLASSES = [
    (0, "background", (0, 0, 0)),
    (LABEL_TARGET, "target", (230, 40, 40)),
    (LABEL_OCCLUDER, "occluder", (40, 200, 60)),
    (LABEL_STEM, "stem", (160, 120, 40)),
]
# per-step scalars plotted; p_ref_measured only where the controller's p_ref was filtered
SCALARS: tuple[str, ...] = ("f_ref", "p_ref", "m_ref", "grad_norm", "angle_to_logged_deg")
SCALARS += ("angle_to_true_deg", "p_ref_measured")
JPEG_QUALITY = 90  # colour images are JPEG-encoded unless raw images are asked for


def physical_order(geometry: ArrayGeometry) -> list[int]:
    """Camera indices row by row as they sit on the array seen from behind (x right,
    y down): the order a 3-column grid of views must take."""
    v = geometry.offsets
    return sorted(
        range(geometry.n_cameras),
        key=lambda i: (round(float(v[i, 1]), 9), round(float(v[i, 0]), 9)),
    )


def blueprint(geometry: ArrayGeometry, scalars: Iterable[str] = SCALARS) -> rrb.Blueprint:
    views = [
        rrb.Spatial2DView(origin=f"world/array/cam_{i}", name=f"camera {i}")
        for i in physical_order(geometry)
    ]
    plots = [rrb.TimeSeriesView(origin=f"plots/{name}", name=name) for name in scalars]
    plots.append(rrb.TimeSeriesView(origin="plots/p", name="p per camera"))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Grid(*views, grid_columns=3, name="array views"),
            rrb.Vertical(
                rrb.Spatial3DView(origin="world", name="3-D"),
                rrb.Grid(*plots, grid_columns=2, name="plots"),
                row_shares=[3, 2],
            ),
            column_shares=[3, 2],
        )
    )


def _static_scene(
    rec: rr.RecordingStream,
    geometry: ArrayGeometry,
    scene: Mapping[str, Any] | None,
    size: tuple[int, int],
) -> None:
    """The annotation classes, the array's cameras (pinholes of the recorded images'
    ``size`` (w, h) with the geometry's field of view) and the simulated scene."""
    rec.log(
        "world",
        rr.AnnotationContext(
            [rr.AnnotationInfo(id=i, label=name, color=c) for i, name, c in CLASSES]
        ),
        static=True,
    )
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    w, h = size
    fx, fy = focal_lengths(size, geometry.fov_deg)
    for i, v in enumerate(geometry.offsets):
        path = f"world/array/cam_{i}"
        rec.log(path, rr.Transform3D(translation=v), static=True)
        rec.log(
            path,
            rr.Pinhole(
                focal_length=[fx, fy],
                resolution=[w, h],
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=0.05,
            ),
            static=True,
        )
    if not scene:
        return
    t = scene["target"]
    rec.log(
        "world/scene/target",
        rr.Ellipsoids3D(
            centers=[t["centre"]], half_sizes=[t["radii"]], colors=[(230, 40, 40)], class_ids=[1]
        ),
        static=True,
    )
    for k, occ in enumerate(scene.get("occluders", [])):
        n, e1, e2 = leaf_frame(occ)
        R = np.column_stack([e1, e2, n])
        q = list(matrix_to_quat(R))
        rec.log(
            f"world/scene/leaf_{k}",
            rr.Ellipsoids3D(
                centers=[occ["centre"]],
                half_sizes=[[occ["axes"][0], occ["axes"][1], 0.001]],
                quaternions=[q],
                colors=[(40, 200, 60)],
                class_ids=[2],
            ),
            static=True,
        )


def write_trial(
    rec: rr.RecordingStream,
    steps: Iterable[Step],
    geometry: ArrayGeometry,
    segmenter: Segmenter | None,
    rows: dict[int, dict[str, Any]],
    scalars: Iterable[str] = SCALARS,
    jpeg_quality: int | None = JPEG_QUALITY,
) -> int:
    """Log every step of one trial into ``rec``; ``rows`` are replay values by step.
    Colour images are JPEG-encoded at ``jpeg_quality`` (None: raw); each camera's p goes
    to ``plots/p/cam_<i>``."""
    positions: list[np.ndarray] = []
    scene_done = False
    n = 0
    for step in steps:
        if not scene_done:
            size = (
                (step.images[0].rgb.shape[1], step.images[0].rgb.shape[0])
                if step.images
                else geometry.image_size
            )
            _static_scene(
                rec, geometry, step.ground_truth.scene if step.ground_truth else None, size
            )
            scene_done = True
        rec.set_time("step", sequence=step.index)
        rec.set_time("capture_time", timestamp=np.datetime64(int(step.t_ns), "ns"))
        pose = np.asarray(step.ee_pose)
        positions.append(pose[:3, 3].copy())
        rec.log("world/array", rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))
        rec.log("world/trajectory", rr.LineStrips3D([np.array(positions)], colors=[(220, 30, 30)]))
        for im in step.images:
            path = f"world/array/cam_{im.index}"
            if im.encoded is not None and im.encoded_format == "jpeg":
                rec.log(
                    f"{path}/image", rr.EncodedImage(contents=im.encoded, media_type="image/jpeg")
                )
            else:
                image = rr.Image(contiguous_rgb(im.rgb))
                rec.log(
                    f"{path}/image", image if jpeg_quality is None else image.compress(jpeg_quality)
                )
            labels = _segmentation(step, im, segmenter)
            if labels is not None:
                rec.log(f"{path}/segmentation", rr.SegmentationImage(labels, opacity=0.5))
        row = rows.get(step.index)
        if row:
            grad = np.array([row["grad_x"], row["grad_y"], row["grad_z"]])
            scale = 0.02 / max(float(np.linalg.norm(grad)), 1e-12)
            rec.log(
                "world/gradient",
                rr.Arrows3D(
                    origins=[pose[:3, 3]],
                    vectors=[pose[:3, :3] @ grad * scale],
                    colors=[(60, 120, 250)],
                ),
            )
            for name in scalars:
                if name in row and np.isfinite(row[name]):
                    rec.log(f"plots/{name}", rr.Scalars(float(row[name])))
            for i in range(geometry.n_cameras):
                value = row.get(f"p_{i}")
                if value is not None and np.isfinite(value):
                    rec.log(f"plots/p/cam_{i}", rr.Scalars(float(value)))
        lv = step.logged
        if lv is not None and lv.pose_delta is not None and np.all(np.isfinite(lv.pose_delta)):
            rec.log(
                "world/step_command",
                rr.Arrows3D(
                    origins=[pose[:3, 3]],
                    vectors=[pose[:3, :3] @ lv.pose_delta[:3]],
                    colors=[(250, 200, 40)],
                ),
            )
        n += 1
    return n


def _segmentation(step: Step, im: Any, segmenter: Segmenter | None) -> np.ndarray | None:
    gt = step.ground_truth.labels.get(im.index) if step.ground_truth else None
    if gt is not None:
        return np.ascontiguousarray(gt)
    if segmenter is None:
        return None
    target = segmenter.segment(im.rgb).mask  # any non-zero value (a 0/1 mask's too)
    return target.astype(np.uint8) * np.uint8(LABEL_TARGET)


def save_rrd(
    path: Path,
    trial_id: str,
    steps: Iterable[Step],
    geometry: ArrayGeometry,
    segmenter: Segmenter | None,
    rows: dict[int, dict[str, Any]],
    properties: dict[str, Any] | None = None,
    jpeg_quality: int | None = JPEG_QUALITY,
) -> int:
    """Write one trial to ``path`` (.rrd) with the default blueprint and the trial's
    ``properties`` (method, condition, dA, stop reason, settings) as recording properties;
    returns steps logged. m is plotted only where the replay weighted it (some m != 0)."""
    m = [r.get("m_ref", 0.0) for r in rows.values()]
    shown = {
        "m_ref": any(v and np.isfinite(v) for v in m),
        "p_ref_measured": any("p_ref_measured" in r for r in rows.values()),
    }
    scalars = [s for s in SCALARS if shown.get(s, True)]
    rec = rr.RecordingStream("mts-eval", recording_id=trial_id)
    rec.save(str(path), default_blueprint=blueprint(geometry, scalars))
    rec.send_recording_name(trial_id)
    if properties:
        rec.send_property("trial", rr.AnyValues(**{k: _plain(k, v) for k, v in properties.items()}))
    n = write_trial(rec, steps, geometry, segmenter, rows, scalars, jpeg_quality)
    rec.flush()
    rec.disconnect()
    return n


# Recording properties sent as numbers; every other property is text. Rerun fixes the type
# of a property name at its first use in a process, so a name must never change type: a
# text field that is empty in one trial (NaN from a CSV) and set in the next was dropped.
NUMERIC_PROPERTIES = frozenset(
    (
        "steps",
        "recorded_steps",
        "p_0",
        "p_N",
        "delta_area_pct",
        "area_ratio",
        "f_N",
        "path_length",
        "dropped_captures",
        "angle_to_true_deg",
        "angle_to_full_deg",
    )
)


def _plain(key: str, v: Any) -> Any:
    """The value of property ``key`` as AnyValues takes it: a float for the numeric
    properties (NaN when missing), else text ("-" when missing or empty: Rerun drops an
    empty text)."""
    missing = v is None or (isinstance(v, float) and math.isnan(v))
    if key in NUMERIC_PROPERTIES:
        return math.nan if missing else float(v)
    return "-" if missing or v == "" else str(v)


def trial_rrds(
    inputs: list[Any],
    rig: Any,
    steps: Any,
    config: Any,
    out_dir: Path,
    only: str | None = None,
    skip: frozenset[str] = frozenset(),
    trials: Any = None,
    raw_images: bool = False,
    jobs: int = 1,
    said: Said | None = None,
) -> tuple[list[Path], list[dict[str, str]]]:
    """One .rrd per trial into ``out_dir`` (``steps``: the replay's per-step table;
    ``trials``: its per-trial table, for the recording properties), except the recordings
    in ``skip`` (failed already), on ``jobs`` processes (``said`` is told when a worker
    died and its tasks were run again). A trial that fails here is listed and the others
    go on: returns the files written and the failures, in input order."""
    out_dir.mkdir(parents=True, exist_ok=True)
    records = [] if trials is None or not len(trials) else trials.to_dict("records")
    by_id = {str(r["trial"]): r for r in records}
    todo = [inp for inp in inputs if str(inp.path) not in skip]
    if only is None and jobs > 1 and len(todo) > 1:
        results = _rrds_in_processes(
            todo, rig, steps, config, out_dir, by_id, raw_images, jobs, said
        )
    else:
        seg = _segmenter(config)
        results = [
            _one_rrd(inp, rig, steps, config, seg, out_dir, only, by_id, raw_images) for inp in todo
        ]
    written = [r for r in results if isinstance(r, Path)]
    return written, [r for r in results if isinstance(r, dict)]


RrdResult = Path | dict[str, str] | None  # written, failed, or another trial than ``only``


def _segmenter(config: Any) -> Segmenter | None:
    """The replay's segmenter; none where p was logged (masks then come from ground truth
    where the recording has it)."""
    from mts_eval.replay import LOGGED
    from mts_eval.segment import get_segmenter

    return None if config.segmenter == LOGGED else get_segmenter(config.segmenter)


def _one_rrd(
    inp: Any,
    rig: Any,
    steps: Any,
    config: Any,
    seg: Segmenter | None,
    out_dir: Path,
    only: str | None,
    by_id: dict[str, dict[str, Any]],
    raw_images: bool,
) -> RrdResult:
    """One input's .rrd, or its failure (with one trial named, only its recording is
    verified against the replay)."""
    from mts_eval.importers import open_input, verify_replayed
    from mts_eval.replay import failure

    try:
        src = open_input(inp, rig, verify=only is None)
        try:
            if only is not None:
                if src.trial_id != only:
                    return None
                verify_replayed(inp)
            rows = _step_rows(steps[steps["trial"] == src.trial_id] if len(steps) else steps)
            record = by_id.get(src.trial_id, {})
            return _write_rrd(src, rows, record, config, seg, out_dir, raw_images)
        finally:
            src.close()
    except MtsError as err:
        return failure(inp.path, "rerun", err)


def _rrds_in_processes(
    todo: list[Any],
    rig: Any,
    steps: Any,
    config: Any,
    out_dir: Path,
    by_id: dict[str, dict[str, Any]],
    raw_images: bool,
    jobs: int,
    said: Said | None,
) -> list[RrdResult]:
    """``_one_rrd`` of each input on ``jobs`` processes. Each trial's id is read here first
    (its recording opened, not read), so that a task carries only that trial's steps and
    properties; a worker that dies fails only its trial."""
    from mts_eval.importers import open_input
    from mts_eval.parallel import parallel_map
    from mts_eval.replay import failure

    by_trial = dict(tuple(steps.groupby("trial", sort=False))) if len(steps) else {}
    results: list[RrdResult] = []
    tasks, where = [], []
    for inp in todo:
        try:
            src = open_input(inp, rig, verify=False)
            trial_id = src.trial_id
            src.close()
        except MtsError as err:
            results.append(failure(inp.path, "rerun", err))
            continue
        rows = _step_rows(by_trial.get(trial_id))
        record = by_id.get(trial_id, {})
        tasks.append((inp, rig, trial_id, rows, record, config, out_dir, raw_images))
        where.append(len(results))
        results.append(None)
    done = parallel_map(_rrd_task, tasks, jobs, died=_rrd_died, said=said)
    for k, res in zip(where, done, strict=True):
        results[k] = res
    return results


def _step_rows(steps: Any) -> dict[int, dict[str, Any]]:
    """One trial's replay rows (its part of steps.parquet) by step; none for no table."""
    return {} if steps is None else {int(r["step"]): r for r in steps.to_dict("records")}


def _rrd_task(task: tuple[Any, ...]) -> RrdResult:
    """A worker's .rrd of one trial: its recording verified against the replay, and read
    as the trial the parent found there."""
    from mts_eval.importers import open_input
    from mts_eval.replay import failure

    inp, rig, trial_id, rows, record, config, out_dir, raw_images = task
    try:
        src = open_input(inp, rig)
        try:
            if src.trial_id != trial_id:
                raise MtsError(f"now holds trial {src.trial_id!r}, not {trial_id!r}: it changed")
            return _write_rrd(src, rows, record, config, _segmenter(config), out_dir, raw_images)
        finally:
            src.close()
    except MtsError as err:
        return failure(inp.path, "rerun", err)


def _rrd_died(task: tuple[Any, ...], why: str) -> dict[str, str]:
    from mts_eval.replay import failure

    return failure(task[0].path, "rerun", MtsError(f"the process writing its .rrd died: {why}"))


def _write_rrd(
    src: Any,
    rows: dict[int, dict[str, Any]],
    record: dict[str, Any],
    config: Any,
    seg: Segmenter | None,
    out_dir: Path,
    raw_images: bool,
) -> Path:
    """The .rrd of one opened trial, with its replay ``rows`` per step and its trials.csv
    ``record`` and the settings as recording properties."""
    from dataclasses import asdict

    from mts_eval.fileio import code_digest
    from mts_eval.replay import trial_geometry

    geometry = trial_geometry(src.meta, src.rig, config.geometry)
    path = out_dir / rrd_name(src.trial_id)
    settings = {f"setting_{k}": v for k, v in asdict(config).items() if v is not None}
    properties = {**record, **settings, "mts_eval_code": code_digest()}
    quality = None if raw_images else JPEG_QUALITY
    save_rrd(path, src.trial_id, src.steps(), geometry, seg, rows, properties, quality)
    return path
