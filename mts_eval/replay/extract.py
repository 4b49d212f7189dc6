"""Reading and segmenting one trial, once: per step and camera p (for every threshold of
a sweep), the joints, the reference centroid, positions, the logged values and a
single-view estimator's output (``TrialData``)."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mts_eval.errors import MtsError
from mts_eval.estimators import get_estimator
from mts_eval.geometry import ArrayGeometry, get_geometry
from mts_eval.importers import RigProfile, TrialInput, open_input, rig_assumed
from mts_eval.importers.build import UNVERIFIED, ImportReport
from mts_eval.kinematics import Robot, default_robot, load_robot
from mts_eval.model import LoggedValues
from mts_eval.replay.config import DEFAULTS, LOGGED
from mts_eval.segment import get_segmenter
from mts_eval.segment.base import SupportsSweep, require_shares, segment_batch, sweep_batch


@dataclass
class TrialData:
    """What replay extracts from one trial, once: per step and camera p (for each tau of
    a sweep), the joints, the reference centroid, positions and the logged values.
    ``geometry`` is the trial's recorded (else the rig's) array; m is computed per
    geometry on demand (``manipulability``) and kept."""

    trial_id: str
    method: str
    condition: dict[str, Any]
    source: str
    geometry: ArrayGeometry
    t_ns: NDArray[np.int64]
    p: NDArray[np.float64]  # (steps, cameras, taus)
    q: NDArray[np.float64] | None  # (steps, joints) in the robot's order, None without joints
    centroid: NDArray[np.float64]  # (steps, 2) of the reference camera (NaN if none)
    ref_size: NDArray[np.float64]  # (steps, 2): its image's width and height (NaN if none)
    position: NDArray[np.float64]  # (steps, 3) end effector in the base frame
    logged_p_ref: NDArray[np.float64]
    logged_grad: NDArray[np.float64]  # (steps, 3), NaN where not logged
    logged_delta: NDArray[np.float64]
    grad_true: NDArray[np.float64] | None = None  # (steps, 2, 3): at h and h_fine
    from_log: NDArray[np.bool_] | None = None  # steps with no camera images: p_ref logged
    taus: tuple[float, ...] = ()
    notes: list[str] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)  # captures the import dropped
    far: list[str] = field(default_factory=list)  # captures with a pose or joints of another time
    uniform: dict[int, int] = field(default_factory=dict)  # camera -> its one-colour images
    unlogged: int = 0  # steps without the controller's logged values, where others have them
    # each camera's offset as the recording's tf has it (metres; cameras it names only)
    camera_offsets: dict[int, tuple[float, float, float]] = field(default_factory=dict)
    recorded: dict[str, Any] = field(default_factory=dict)
    assumed: dict[str, Any] = field(default_factory=dict)  # what the importer assumed
    m_cache: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    # the true-gradient columns per (form, geometry, threshold, filter): no weight changes them
    truth_cache: dict[tuple[Any, ...], dict[str, NDArray[Any]]] = field(default_factory=dict)
    robot: Robot | None = None  # the rig's robot, whose joints ``q`` are
    robot_assumed: bool = False  # the rig names no URDF: ``robot`` is the shipped one
    # a single-view estimator's output per step: direction (steps, 3), pitch and roll
    # (steps, 2); NaN at steps without a reference image or without pitch and roll
    est_dir: NDArray[np.float64] | None = None
    est_pitch_roll: NDArray[np.float64] | None = None
    # (steps, cameras): the images' p where the controller logged filtered ones (its
    # moving average), which then score the trial; None where p is the measurement
    p_measured: NDArray[np.float64] | None = None
    p_source: str = "images"  # where p comes from (``_p_source``)
    clock_offset_s: float = math.nan  # the cameras' clock less the pose's or joints'
    unstamped: int = 0  # messages without a header stamp, placed at their receive time
    extra_logged: int = 0  # logged messages beside another for one capture, not used
    static_changes: int = 0  # static transforms of the pose chain that changed value
    repeated_stamps: int = 0  # tf or joint samples at a held time with another value
    mixed_sources: int = 0  # cameras read from another kind of topic than most (segmented)
    # how far the robot's forward kinematics at the recorded joints moves the reference
    # camera from where the recorded pose moves it (``fk_error_mm``); NaN without joints
    fk_error_mm: float = math.nan
    logged_late: int = 0  # steps whose logged values came later than the sync tolerance
    tolerance_share: float = math.nan  # the sync tolerance over the cameras' frame period
    unverified_chunks: int = 0  # MCAP chunks read without a CRC to verify them against


def rig_robot(rig: RigProfile) -> Robot:
    """The rig's robot: its profile's URDF and reference-camera frame, else the shipped
    UR5-on-lift."""
    path = rig.urdf_path()
    return default_robot() if path is None else load_robot(str(path), rig.robot_frame)


def _logged_p(step: Any, n: int, ref: int) -> tuple[NDArray, Any]:
    """p and the reference centroid as the controller logged them (segmenter 'logged')."""
    lv = step.logged
    if lv is not None and lv.pixel_sizes is None and lv.p_ref is not None:
        p = np.full((n, 1), np.nan)  # p_ref only (the authors' files)
        p[ref] = _logged_p_ref(step, ref)
        return p, {ref: None}
    if lv is None or lv.pixel_sizes is None or lv.pixel_sizes.size != n:
        images = (
            f"; it has {len(step.images)} image(s): an image segmenter scores it"
            if step.images
            else ""
        )
        raise MtsError(
            f"step {step.index}: no logged pixel sizes for {n} cameras (segmenter 'logged')"
            + images
        )
    _shares(lv.pixel_sizes, step, "pixel size")
    if lv.pixel_sizes_unfiltered is not None and lv.pixel_sizes_unfiltered.size == n:
        _shares(lv.pixel_sizes_unfiltered, step, "unfiltered pixel size")
    cx = lv.centre_x[ref] if lv.centre_x is not None and lv.centre_x.size == n else np.nan
    cy = lv.centre_y[ref] if lv.centre_y is not None and lv.centre_y.size == n else np.nan
    return lv.pixel_sizes[:, None].copy(), {ref: None if np.isnan(cx) else (cx, cy)}


SHARE_SLACK = 0.5  # how far beyond [0, 1] a logged p may lie: the authors' noise is unclipped


def _shares(values: NDArray[np.float64], step: Any, what: str, camera: int = 0) -> None:
    """Logged pixel sizes are shares of the image, eq. 1's p in [0, 1] (with the authors'
    unclipped N(0, sigma) noise, a little beyond): a NaN, or a value far beyond (a pixel
    count, a percentage), is an error line, not a score."""
    bad = np.flatnonzero(~(np.abs(values - np.clip(values, 0, 1)) <= SHARE_SLACK))
    if bad.size:
        i = int(bad[0])
        raise MtsError(
            f"step {step.index}: logged {what} {float(values[i])!r} of camera {camera + i} is "
            "not a share of the image in [0, 1]"
        )


def _logged_p_ref(step: Any, ref: int) -> float:
    """The step's logged p_ref, checked as a share (``_shares``)."""
    p_ref = float(step.logged.p_ref)
    _shares(np.array([p_ref]), step, "p_ref", ref)
    return p_ref


def _camera_p(
    seg: Any,
    step: Any,
    taus: tuple[float, ...],
    n: int,
    ref: int,
    sweeps: bool = False,
    threads: int = 1,
) -> tuple[NDArray, Any]:
    """(cameras, taus) p of one step, and the reference camera's centroid (tau 0; None
    when a sweep gives p only), the images segmented on ``threads`` threads where the
    segmenter can. A step may hold every camera, the reference camera only (an end
    image: the other cameras' p are NaN) or none (p_ref then comes from the log); any
    other gap is an error naming the cameras."""
    out = np.full((n, max(len(taus), 1)), np.nan)
    present = {im.index for im in step.images}
    missing = sorted(set(range(n)) - present)
    if missing and present and present != {ref}:
        raise MtsError(f"step {step.index}: no image from camera(s) {missing}")
    sizes: dict[tuple[int, int], list[int]] = {}
    for im in step.images:
        sizes.setdefault(im.size, []).append(im.index)
    if len(sizes) > 1:  # the same view at another resolution segments to another p
        said = "; ".join(f"{w}x{h}: camera(s) {cams}" for (w, h), cams in sizes.items())
        raise MtsError(
            f"step {step.index}: the cameras' images differ in size ({said}): their p are "
            "not comparable"
        )
    if not present:
        lv = step.logged
        if lv is None or lv.p_ref is None:
            raise MtsError(f"step {step.index}: no camera images and no logged p_ref")
        out[ref] = _logged_p_ref(step, ref)
    ref_c = None
    images = [im.rgb for im in step.images]
    if sweeps:  # a segmenter with a tau sweep (SupportsSweep), and taus
        for im, p in zip(step.images, sweep_batch(seg, images, taus, threads), strict=True):
            out[im.index] = p
    else:
        truth = step.ground_truth
        labels = [truth.labels.get(im.index) if truth else None for im in step.images]
        for im, s in zip(step.images, segment_batch(seg, images, labels, threads), strict=True):
            out[im.index] = s.p
            ref_c = s.centroid if im.index == ref else ref_c
    cams = [im.index for im in step.images]
    require_shares(out[cams], seg, f"step {step.index}", cams)
    return out, {ref: ref_c}


def uniform_cameras(step: Any, p: NDArray[np.float64]) -> list[int]:
    """The cameras of a step whose image is one colour throughout and scores p = 0 at
    every threshold: a dead, covered or unexposed camera, whose p = 0 would pull the
    gradient toward the others. (Checked only where p = 0, so it costs nothing else.)"""
    return [im.index for im in step.images if not p[im.index].any() and _one_colour(im.rgb)]


def _one_colour(rgb: NDArray[np.uint8]) -> bool:
    """Every pixel the same colour (three pixels compared first: most images differ there)."""
    h, w = rgb.shape[:2]
    first = rgb[0, 0]
    if (rgb[h // 2, w // 2] != first).any() or (rgb[-1, -1] != first).any():
        return False
    return bool((rgb == first).all())


def extract(
    inp: TrialInput,
    rig: RigProfile | None,
    segmenter: str,
    taus: tuple[float, ...] = (),
    strict: bool = False,
    estimator: str | None = None,
    threads: int = 1,
) -> TrialData:
    """Read one trial and compute its per-step, per-camera quantities (see TrialData).

    ``taus`` (log thresholds, ascending) sweep a rotated-HSV Gaussian segmenter. A capture
    the synchroniser dropped (a camera without an image for it) is noted in the trial
    (``dropped``), or with ``strict`` is an error. ``estimator`` (a spec) runs a
    single-view estimator on every step's reference image. Each capture's images are
    segmented on ``threads`` threads where the segmenter can (the same p)."""
    assumed_rig = rig_assumed(inp, rig)  # the default's, said
    src = open_input(inp, rig)
    rig = src.rig
    geometry = trial_geometry(src.meta, rig)
    seg = None if segmenter == LOGGED else get_segmenter(segmenter)
    robot = rig_robot(rig)
    single = None if estimator is None else get_estimator(estimator)
    try:
        rows, uniform = _read_steps(src, seg, taus, geometry, robot, single, threads)
    finally:
        src.close()
    if not rows["t"]:  # a source that yields no step (the bag readers refuse one before)
        raise MtsError(f"{inp.path}: the trial holds no step")
    # what the import did (an authors' file has no report: nothing to say)
    rep = src.report if isinstance(src.report, ImportReport) else ImportReport()
    dropped, far = list(rep.dropped_captures), list(rep.far_samples)
    if (dropped or far or rep.backward_stamps) and strict:
        said = rep.backward_stamps + dropped + far
        more = f" (and {len(said) - 1} more)" if len(said) > 1 else ""
        raise MtsError(f"{inp.path}: {said[0]}{more}; strict checking refuses it")
    lacking = [q for q in rows["q"] if isinstance(q, str)]
    qs = None if lacking else np.array(rows["q"])
    grad_true = np.array(rows["gt"], float).reshape(-1, 2, 3)
    p_all = np.array(rows["p"])
    from_log = np.all(np.isnan(p_all[:, geometry.others, 0]), axis=1)
    logged_grad = np.array(rows["lg"], float)
    notes = [str(n) for n in src.meta.get("notes", [])] + dropped + far
    p_measured = None if seg is not None else _measured(p_all, rows["pu"], src.meta, notes)
    source = _p_source(seg is None, p_measured is not None, src.meta, src.method, segmenter)
    notes += _trial_notes(rig, geometry, uniform, rep, seg is None, len(rows["t"]), lacking)
    if from_log.any():
        n_logged = int(np.all(np.isfinite(logged_grad[from_log]), axis=1).sum())
        notes.append(
            f"{int(from_log.sum())} step(s) without the other cameras' p: the gradient as "
            f"logged at {n_logged} of them"
        )
    est = np.array(rows["est"]) if single else None
    return TrialData(
        src.trial_id,
        src.method,
        dict(src.condition),
        str(inp.path),
        geometry,
        np.array(rows["t"], np.int64),
        p_all,
        qs,
        np.array(rows["c"]),
        np.array(rows["wh"], float).reshape(-1, 2),
        np.array(rows["T"])[:, :3, 3],
        np.array(rows["lp"], float),
        logged_grad,
        np.array(rows["ld"], float),
        grad_true if np.isfinite(grad_true).any() else None,
        from_log if from_log.any() else None,
        taus,
        notes,
        dropped,
        far,
        dict(uniform),
        rep.unlogged_steps,
        dict(rep.camera_offsets),
        recorded_params(src.meta),
        {**assumed_rig, **dict(src.meta.get("assumed") or {}), **_segmenter_assumed(seg, taus)},
        robot=robot,
        robot_assumed=rig.urdf is None,
        est_dir=None if est is None else est[:, :3].reshape(-1, 3),
        est_pitch_roll=None if est is None else est[:, 3:].reshape(-1, 2),
        p_measured=p_measured,
        p_source=source,
        clock_offset_s=rep.clock_offset_s,
        unstamped=sum(rep.unstamped.values()),
        extra_logged=rep.extra_logged,
        static_changes=len(rep.static_changes),
        repeated_stamps=rep.repeated_stamps,
        mixed_sources=_odd_cameras(rep.camera_sources) if seg is not None else 0,
        logged_late=rep.logged_late,
        tolerance_share=rep.tolerance_share,
        unverified_chunks=rep.unverified_chunks,
        fk_error_mm=fk_error_mm(robot, qs, rows["T"]),
    )


ROW_KEYS = ("t", "p", "pu", "q", "c", "wh", "T", "lp", "lg", "ld", "gt", "est")


def _read_steps(
    src: Any,
    seg: Any,
    taus: tuple[float, ...],
    geometry: ArrayGeometry,
    robot: Robot,
    single: Any,
    threads: int,
) -> tuple[dict[str, list[Any]], Counter[int]]:
    """One pass over the trial's steps: per step its time, p (cameras x taus), unfiltered
    logged p, joints (or why none), reference centroid and image size, pose, logged
    p_ref, gradient and move, true gradient and the estimator's output (ROW_KEYS); and
    per camera its images of one colour that score p = 0 (``seg`` None: p as logged)."""
    sweeps = bool(taus) and isinstance(seg, SupportsSweep)  # a Protocol check: once, not per image
    n, ref = geometry.n_cameras, geometry.ref_index
    rows: dict[str, list[Any]] = {k: [] for k in ROW_KEYS}
    uniform: Counter[int] = Counter()
    for step in src.steps():
        if seg is None:
            p, cents = _logged_p(step, n, ref)
        else:
            p, cents = _camera_p(seg, step, taus, n, ref, sweeps, threads)
            uniform.update(uniform_cameras(step, p))
        ref_c = cents.get(ref)
        if sweeps and ref_c is None:
            ref_c = seg.segment(step.image(ref).rgb).centroid
        lv, truth = step.logged, step.ground_truth
        grad_true = truth.true_gradient if truth else None
        row = {
            "t": step.t_ns,
            "p": p,
            "pu": _unfiltered(lv, n),
            "q": _joints(robot, step),
            "c": ref_c if ref_c is not None else (math.nan, math.nan),
            "wh": _ref_size(step, ref),
            "T": step.ee_pose,
            "lp": lv.p_ref if lv and lv.p_ref is not None else math.nan,
            "lg": lv.gradient if lv and lv.gradient is not None else np.full(3, np.nan),
            "ld": lv.pose_delta[:3] if lv and lv.pose_delta is not None else np.full(3, np.nan),
            "gt": (
                np.full((2, 3), np.nan)
                if grad_true is None
                else [grad_true.grad_p, grad_true.grad_p_fine]
            ),
        }
        if single is not None:
            row["est"] = _single_view(single, step, ref)
        for key, value in row.items():
            rows[key].append(value)
    return rows, uniform


def _trial_notes(
    rig: RigProfile,
    geometry: ArrayGeometry,
    uniform: Counter[int],
    rep: ImportReport,
    logged: bool,
    n_steps: int,
    lacking: list[str],
) -> list[str]:
    """What the trial's reading says: a geometry of its own, one-colour images, the
    import's checks (which topics the images came from does not matter for p as
    ``logged``), steps without logged values or without m(q)."""
    notes = []
    if geometry.spec != get_geometry(rig.geometry).spec:  # the recording names its own
        notes.append(f"geometry {geometry.spec} as recorded, not rig {rig.name}'s {rig.geometry}")
    if uniform:
        per_camera = ", ".join(f"camera {i}: {k}" for i, k in sorted(uniform.items()))
        notes.append(f"images of one colour throughout, scored p = 0 ({per_camera})")
    import_notes = rep.check_notes()
    if logged:
        import_notes.pop("cameras")
    notes += [note for kind in import_notes.values() for note in kind]
    if rep.unlogged_steps:
        notes.append(
            f"{rep.unlogged_steps} of {n_steps} step(s) without the controller's logged "
            "values (captures while the arm moved?): every capture is a step unless the "
            'rig profile says steps = "logged"'
        )
    if lacking:
        notes.append(f"{len(lacking)} of {n_steps} step(s) without m(q): {lacking[0]}")
    if rep.unverified_chunks:
        notes.append(f"{rep.unverified_chunks} {UNVERIFIED}")
    return notes


def _odd_cameras(sources: dict[str, list[int]]) -> int:
    """The cameras read from another kind of topic than most of the trial's."""
    return sum(len(c) for c in sources.values()) - max(map(len, sources.values()), default=0)


def _segmenter_assumed(seg: Any, taus: tuple[float, ...]) -> dict[str, str]:
    """What the segmenter's spec left to its defaults (a segmenter that says), for the
    trial's ``assumed``."""
    said = getattr(seg, "assumed", None)
    return dict(said(swept=bool(taus))) if callable(said) else {}


def _p_source(
    logged: bool, unfiltered: bool, meta: dict[str, Any], method: str, segmenter: str
) -> str:
    """Where the trial's p come from, in a phrase that says what differs from the run: a
    simulated run records the segmenter its controller measured p with and the noise it
    added (``segmenter``: the replay's spec)."""
    if logged:
        return (
            "log, unfiltered (the filtered p drive the gradient and stop)" if unfiltered else "log"
        )
    differs = []
    ran = meta.get("segmenter")
    if isinstance(ran, str) and ran != segmenter:
        differs.append(f"segmented by {segmenter}, not by {ran} as in the run")
    params = meta.get("params")
    sigma = 0.0
    if isinstance(params, dict) and method != "naive":  # the naive loop adds no noise
        sigma = float(params.get("sigma") or 0)
    if sigma > 0:
        differs.append(f"without the N(0, {sigma:g}) noise the simulator's controller added to p")
    if not differs:
        return "images"
    return f"images, {' and '.join(differs)} (segmenter 'logged' gives the p it used)"


def _unfiltered(lv: LoggedValues | None, n: int) -> NDArray[np.float64]:
    """The step's logged unfiltered pixel sizes (n), NaN where it logged none."""
    u = None if lv is None else lv.pixel_sizes_unfiltered
    return np.asarray(u, float) if u is not None and u.size == n else np.full(n, np.nan)


def _measured(
    p: NDArray[np.float64],
    unfiltered: list[NDArray[np.float64]],
    meta: dict[str, Any],
    notes: list[str],
) -> NDArray[np.float64] | None:
    """The images' p where the controller logged filtered ones (segmenter 'logged'), for
    the trial's p_0, p_N, delta-A and f_N; None where its logged p are the measurement.

    The authors' ROS controller logged ``pixel_sizes`` through its moving average (the
    first value of a camera is p / 5) and the measurement as ``pixel_sizes_unfiltered``.
    The simulator records whether its controller filtered (``moving_average`` in its
    params); a recording that does not say (no params, or params without that key) is
    taken as filtered where the two differ."""
    params = meta.get("params")
    if isinstance(params, dict) and params.get("moving_average") is False:
        return None
    u, p0 = np.array(unfiltered, float), p[:, :, 0]
    logged, both = np.isfinite(p0), np.isfinite(p0) & np.isfinite(u)
    if np.array_equal(u[both], p0[both]):  # none logged, or the same: not filtered
        return None
    if not both[logged].all():
        notes.append(
            "the logged pixel sizes differ from the unfiltered ones, which some steps lack: "
            "p_0, p_N, delta-A and f_N use the controller's (possibly filtered) values"
        )
        return None
    notes.append(
        "p_0, p_N, delta-A and f_N from the logged unfiltered pixel sizes; the gradient and "
        f"the stop from the controller's filtered ones (up to "
        f"{np.max(np.abs(u - p0)[both]):.3g} apart)"
    )
    return np.where(logged, u, np.nan)


def _single_view(est: Any, step: Any, ref: int) -> list[float]:
    """The estimator on the step's reference image: direction, pitch, roll (NaN where the
    step has no reference image or the estimator gives no pitch and roll)."""
    image = step.image(ref) if step.images else None
    if image is None:
        return [math.nan] * 5
    out = est.estimate(image.rgb)
    pitch = math.nan if out.pitch is None else out.pitch
    roll = math.nan if out.roll is None else out.roll
    return [*np.asarray(out.direction, dtype=float).tolist(), pitch, roll]


def _ref_size(step: Any, ref: int) -> tuple[float, float]:
    """(width, height) of the step's reference image; NaN where it has none (its p is
    logged): the centroid's pixels are measured against it, not the geometry's size."""
    for im in step.images:
        if im.index == ref:
            return float(im.rgb.shape[1]), float(im.rgb.shape[0])
    return math.nan, math.nan


def fk_error_mm(
    robot: Robot, qs: NDArray[np.float64] | None, poses: list[NDArray[np.float64]]
) -> float:
    """How far the robot's forward kinematics, at each step's recorded joints, moves the
    reference camera from where the recorded pose moves it: the largest distance (mm)
    between the translations of FK(q_0)^-1 FK(q_k) and P_0^-1 P_k, each in its first
    step's frame (so independent of where either puts the base). m(q) is computed on that
    robot: a wrong URDF, ``robot_frame`` or joint unit (degrees) shows here. NaN without
    joints at every step."""
    if qs is None or len(qs) < 2:
        return math.nan
    fk = [robot.frame_pose(q) for q in qs]
    fk0, p0 = np.linalg.inv(fk[0]), np.linalg.inv(poses[0])
    moves = [(fk0 @ f)[:3, 3] - (p0 @ p)[:3, 3] for f, p in zip(fk, poses, strict=True)]
    return 1e3 * float(np.max(np.linalg.norm(moves, axis=1)))


def _joints(robot: Robot, step: Any) -> NDArray[np.float64] | str:
    """The step's joint vector in the robot's order, or why there is none (m then cannot
    be computed and counts as 0, with a note)."""
    if not len(step.joint_names):
        return "no joint states"
    try:
        return robot.joint_vector(step.joint_names, step.joint_positions)
    except MtsError as err:
        return str(err)


def trial_geometry(meta: dict[str, Any], rig: RigProfile, spec: str | None = None) -> ArrayGeometry:
    """The array a trial was taken with: ``spec`` if given, else the one it recorded
    (simulator metadata), else the rig's."""
    recorded = get_geometry(
        meta.get("geometry") or rig.geometry, recorded=meta.get("geometry_definition")
    )
    return get_geometry(spec, recorded) if spec else recorded


def recorded_params(meta: dict[str, Any]) -> dict[str, Any]:
    """The replay parameters a trial recorded: simulator params, then its condition; and
    the recorded run's stop reason (``stop_reason``)."""
    params = {k: v for k, v in dict(meta.get("params") or {}).items() if k in DEFAULTS}
    cond = dict(meta.get("condition") or {})
    params.update({k: cond[k] for k in ("w1", "w2") if cond.get(k) is not None})
    if meta.get("stop_reason"):
        params["stop_reason"] = str(meta["stop_reason"])
    return params
