"""Replay logged trials offline: recompute p, m, f, the gradient, centring and stopping
under chosen parameters, compare with what the controller logged, and measure the trial.

One trial is read once (streamed); per step, each camera's p is computed for every
threshold of the sweep at once and m for every camera, so any (tau, w1, w2, gradient form,
stopping rule) setting is then pure arithmetic on small arrays (see ``evaluate``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mts_eval.errors import MtsError
from mts_eval.estimators import get_estimator
from mts_eval.geometry import ArrayGeometry, get_geometry
from mts_eval.importers import RigProfile, TrialInput, open_input
from mts_eval.kinematics import Robot, default_robot, load_robot
from mts_eval.method import (
    StoppingRule,
    angle_deg,
    centring_angles_all,
    delta_area_pct,
    first_stop,
    length_ratio,
    moving_average,
    window_means,
)
from mts_eval.method.gradient import (
    forward_differences,
    least_squares_gradient,
    relative_differences,
)
from mts_eval.parallel import Progress, parallel_map
from mts_eval.segment import get_segmenter
from mts_eval.segment.base import SupportsSweep

DEFAULTS: dict[str, Any] = {
    "gradient": "relative",
    "w1": 1.0,
    "w2": 0.0,
    "eps": 1.5,
    "p_max": 0.4,
    "k_max": 125,
    "queue_init": 50.0,
    "final_move": False,
    "centring": "full",
}
# Stop reasons of a recorded run that mean the arm could not go on: such a trial is scored
# at its last step with that reason (not censored) when the rule has not stopped it before.
ARM_STOPS = ("unreachable",)
# Methods whose stop the array's rule does not decide: naive moves once; single-view stops
# by its own rule on p_ref. Replay scores them at their recorded end.
RECORDED_STOP = ("naive", "single-view")


@dataclass(frozen=True)
class ReplayConfig:
    """One setting of everything replay recomputes. Fields left None take the value the
    trial recorded (simulator metadata: its parameters and condition), else DEFAULTS (the
    paper's simulation values with the authors' gradient form and stopping queue).
    ``geometry=None`` takes the trial's recorded geometry, else the rig's.
    ``queue_init=0`` means the paper's plain window mean."""

    segmenter: str = "rotated-hsv-gaussian"
    geometry: str | None = None
    gradient: str | None = None
    w1: float | None = None
    w2: float | None = None
    eps: float | None = None
    p_max: float | None = None
    k_max: int | None = None
    queue_init: float | None = None
    final_move: bool | None = None
    centring: str | None = None
    window: int = 5
    stop_on_zero: bool = True
    moving_average: bool = False
    dead_band: float = 0.01
    estimator: str | None = None  # a single-view estimator scored at every step

    def __post_init__(self) -> None:
        """Refuse settings that would give numbers without meaning (NaN f_N, no steps)."""
        ranges = {
            "eps": (0.0, math.inf, "a finite number >= 0"),
            "p_max": (1e-12, 1.0, "in (0, 1]"),
            "w1": (0.0, math.inf, "a finite number >= 0"),
            "w2": (0.0, math.inf, "a finite number >= 0"),
            "k_max": (0, math.inf, "a whole number >= 0"),
            "queue_init": (0.0, math.inf, "a finite number >= 0"),
        }
        for name, (lo, hi, what) in ranges.items():
            v = getattr(self, name)
            if v is None:
                continue
            bad = not (isinstance(v, int | float) and math.isfinite(v) and lo <= v <= hi)
            if bad or (name == "k_max" and v != int(v)):
                raise MtsError(f"{name} must be {what}, got {v!r}")
        if self.w1 == 0 and self.w2 == 0:
            raise MtsError("w1 and w2 are both 0: the objective f = w1 p + w2 m is zero")
        if self.centring not in (None, "full", "half"):
            raise MtsError(f"centring must be 'full' or 'half', got {self.centring!r}")

    def resolve(self, recorded: dict[str, Any]) -> ReplayConfig:
        """Fill unset fields from what the trial recorded, then from DEFAULTS."""
        unset = {k: recorded.get(k, v) for k, v in DEFAULTS.items() if getattr(self, k) is None}
        return replace(self, **unset)

    def assumed(self, recorded: dict[str, Any]) -> dict[str, Any]:
        """The DEFAULTS ``resolve`` falls back on: set neither here nor in the trial."""
        return {k: v for k, v in DEFAULTS.items() if getattr(self, k) is None and k not in recorded}

    def rule(self) -> StoppingRule:
        return StoppingRule(
            float(self.eps),  # type: ignore[arg-type]
            float(self.p_max),  # type: ignore[arg-type]
            int(self.k_max),  # type: ignore[arg-type]
            self.window,
            self.queue_init or None,
            self.stop_on_zero,
        )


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
    position: NDArray[np.float64]  # (steps, 3) end effector in the base frame
    logged_p_ref: NDArray[np.float64]
    logged_grad: NDArray[np.float64]  # (steps, 3), NaN where not logged
    logged_delta: NDArray[np.float64]
    grad_true: NDArray[np.float64] | None = None  # (steps, 2, 3): at h and h_fine
    from_log: NDArray[np.bool_] | None = None  # steps with no camera images: p_ref logged
    taus: tuple[float, ...] = ()
    notes: list[str] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)  # captures the import dropped
    recorded: dict[str, Any] = field(default_factory=dict)
    assumed: dict[str, Any] = field(default_factory=dict)  # what the importer assumed
    m_cache: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    robot: Robot | None = None  # the rig's robot, whose joints ``q`` are
    # a single-view estimator's output per step: direction (steps, 3), pitch and roll
    # (steps, 2); NaN at steps without a reference image or without pitch and roll
    est_dir: NDArray[np.float64] | None = None
    est_pitch_roll: NDArray[np.float64] | None = None


def rig_robot(rig: RigProfile) -> Robot:
    """The rig's robot: its profile's URDF and reference-camera frame, else the shipped
    UR5-on-lift."""
    if rig.urdf is None:
        return default_robot()
    return load_robot(str(rig.resolve(rig.urdf)), rig.robot_frame)


LOGGED = "logged"  # p source: the values the controller logged, not a segmenter


def _logged_p(step: Any, n: int, ref: int) -> tuple[NDArray, Any]:
    """p and the reference centroid as the controller logged them (segmenter 'logged')."""
    lv = step.logged
    if lv is not None and lv.pixel_sizes is None and lv.p_ref is not None:
        p = np.full((n, 1), np.nan)  # p_ref only (the authors' V-REP files)
        p[ref] = lv.p_ref
        return p, {ref: None}
    if lv is None or lv.pixel_sizes is None or lv.pixel_sizes.size != n:
        raise MtsError(
            f"step {step.index}: no logged pixel sizes for {n} cameras (segmenter 'logged')"
        )
    cx = lv.centre_x[ref] if lv.centre_x is not None and lv.centre_x.size == n else np.nan
    cy = lv.centre_y[ref] if lv.centre_y is not None and lv.centre_y.size == n else np.nan
    return lv.pixel_sizes[:, None].copy(), {ref: None if np.isnan(cx) else (cx, cy)}


def _camera_p(
    seg: Any, step: Any, taus: tuple[float, ...], n: int, ref: int
) -> tuple[NDArray, Any]:
    """(cameras, taus) p of one step, and the reference camera's centroid (tau 0; None
    when a sweep gives p only). A step may hold every camera, the reference camera only
    (an end image: the other cameras' p are NaN) or none (p_ref then comes from the log);
    any other gap is an error naming the cameras."""
    out = np.full((n, max(len(taus), 1)), np.nan)
    present = {im.index for im in step.images}
    missing = sorted(set(range(n)) - present)
    if missing and present and present != {ref}:
        raise MtsError(f"step {step.index}: no image from camera(s) {missing}")
    if not present:
        lv = step.logged
        if lv is None or lv.p_ref is None:
            raise MtsError(f"step {step.index}: no camera images and no logged p_ref")
        out[ref] = lv.p_ref
    ref_c = None
    for im in step.images:
        labels = step.ground_truth.labels.get(im.index) if step.ground_truth else None
        if taus and isinstance(seg, SupportsSweep):
            out[im.index] = seg.sweep(im.rgb, taus)
        else:
            s = seg.segment(im.rgb, labels)
            out[im.index] = s.p
            ref_c = s.centroid if im.index == ref else ref_c
    return out, {ref: ref_c}


def extract(
    inp: TrialInput,
    rig: RigProfile | None,
    segmenter: str,
    taus: tuple[float, ...] = (),
    strict: bool = False,
    estimator: str | None = None,
) -> TrialData:
    """Read one trial and compute its per-step, per-camera quantities (see TrialData).

    ``taus`` (log thresholds, ascending) sweep a rotated-HSV Gaussian segmenter. A capture
    the synchroniser dropped (a camera without an image for it) is noted in the trial
    (``dropped``), or with ``strict`` is an error. ``estimator`` (a spec) runs a
    single-view estimator on every step's reference image."""
    src = open_input(inp, rig)
    rig = src.rig
    recorded = recorded_params(src.meta)
    geometry = trial_geometry(src.meta, rig)
    seg = None if segmenter == LOGGED else get_segmenter(segmenter)
    n = geometry.n_cameras
    rows: dict[str, list[Any]] = {k: [] for k in ("t", "p", "q", "c", "x", "lp", "lg", "ld", "gt")}
    rows["est"] = []
    robot = rig_robot(rig)
    single = None if estimator is None else get_estimator(estimator)
    try:
        for step in src.steps():
            if seg is None:
                p, cents = _logged_p(step, n, geometry.ref_index)
            else:
                p, cents = _camera_p(seg, step, taus, n, geometry.ref_index)
            ref_c = cents.get(geometry.ref_index)
            if taus and ref_c is None and isinstance(seg, SupportsSweep):
                ref_c = seg.segment(step.image(geometry.ref_index).rgb).centroid
            q = _joints(robot, step)
            lv = step.logged
            rows["t"].append(step.t_ns)
            rows["p"].append(p)
            rows["q"].append(q)
            rows["c"].append(ref_c if ref_c is not None else (math.nan, math.nan))
            rows["x"].append(np.asarray(step.ee_pose[:3, 3]))
            rows["lp"].append(lv.p_ref if lv and lv.p_ref is not None else math.nan)
            rows["lg"].append(lv.gradient if lv and lv.gradient is not None else np.full(3, np.nan))
            rows["ld"].append(
                lv.pose_delta[:3] if lv and lv.pose_delta is not None else np.full(3, np.nan)
            )
            if single is not None:
                rows["est"].append(_single_view(single, step, geometry.ref_index))
            truth = step.ground_truth.true_gradient if step.ground_truth else None
            rows["gt"].append(
                np.full((2, 3), np.nan) if truth is None else [truth.grad_p, truth.grad_p_fine]
            )
    finally:
        src.close()
    dropped = list(getattr(src.report, "dropped_captures", None) or [])
    if dropped and strict:
        more = f" (and {len(dropped) - 1} more)" if len(dropped) > 1 else ""
        raise MtsError(f"{inp.path}: {dropped[0]}{more}; strict checking refuses it")
    qs = None if any(q is None for q in rows["q"]) else np.array(rows["q"])
    grad_true = np.array(rows["gt"], float).reshape(-1, 2, 3)
    p_all = np.array(rows["p"])
    from_log = np.all(np.isnan(p_all[:, geometry.others, 0]), axis=1)
    logged_grad = np.array(rows["lg"], float)
    notes = [str(n) for n in src.meta.get("notes", [])] + dropped
    if from_log.any():
        n_logged = int(np.all(np.isfinite(logged_grad[from_log]), axis=1).sum())
        notes.append(
            f"{int(from_log.sum())} step(s) without the other cameras' p: the gradient as "
            f"logged at {n_logged} of them"
        )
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
        np.array(rows["x"]),
        np.array(rows["lp"], float),
        logged_grad,
        np.array(rows["ld"], float),
        grad_true if np.isfinite(grad_true).any() else None,
        from_log if from_log.any() else None,
        taus,
        notes,
        dropped,
        recorded,
        dict(src.meta.get("assumed") or {}),
        robot=robot,
        est_dir=np.array(rows["est"])[:, :3].reshape(-1, 3) if single else None,
        est_pitch_roll=np.array(rows["est"])[:, 3:].reshape(-1, 2) if single else None,
    )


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


def _joints(robot: Robot, step: Any) -> NDArray[np.float64] | None:
    """The step's joint vector in the robot's order; None when it has none or they are
    another robot's (m then cannot be computed and counts as 0, with a note)."""
    if not len(step.joint_names):
        return None
    try:
        return robot.joint_vector(step.joint_names, step.joint_positions)
    except MtsError:
        return None


def manipulability(data: TrialData, geometry: ArrayGeometry) -> NDArray[np.float64]:
    """m at every camera offset of ``geometry`` for every step (IK from the recorded
    joints, Algorithm 1 line 5), cached per geometry; zeros, with a note, without joints.
    Camera poses the arm cannot reach score m = 0, as in the simulator."""
    key = f"{geometry.name}:{geometry.offsets.tobytes().hex()}"
    if key not in data.m_cache:
        if data.q is None:
            data.notes.append("no joint states of the rig's robot: m = 0")
            data.m_cache[key] = np.zeros(data.p.shape[:2])
        else:
            robot = data.robot or default_robot()
            m = np.array(
                [
                    robot.camera_manipulabilities(q, geometry.offsets, unreachable="zero")
                    for q in data.q
                ]
            )
            if np.any(m == 0):
                data.notes.append(
                    f"m = 0 for camera poses out of reach at "
                    f"{int(np.any(m == 0, axis=1).sum())} step(s)"
                )
            data.m_cache[key] = m
    return data.m_cache[key]


def _geometry(data: TrialData, spec: str | None) -> ArrayGeometry:
    """The setting's geometry; it must number the cameras as the recording does."""
    if not spec:
        return data.geometry
    g = get_geometry(spec, data.geometry)  # "cameras=plus": a subset of the recorded array
    if (g.n_cameras, g.ref_index) != (data.geometry.n_cameras, data.geometry.ref_index):
        raise MtsError(
            f"geometry {spec!r} has {g.n_cameras} cameras with reference "
            f"{g.ref_index}; the recording has {data.geometry.n_cameras} with "
            f"reference {data.geometry.ref_index}"
        )
    return g


def trial_geometry(meta: dict[str, Any], rig: RigProfile, spec: str | None = None) -> ArrayGeometry:
    """The array a trial was taken with: ``spec`` if given, else the one it recorded
    (simulator metadata), else the rig's."""
    recorded = get_geometry(meta.get("geometry") or rig.geometry)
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


def _gradients(
    form: str | None,
    g: ArrayGeometry,
    p: NDArray[np.float64],
    m: NDArray[np.float64],
    w1: float,
    w2: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Per step: grad_f (eq. 8, in ``form``), its residual, and the differences; NaN rows
    where a step lacks a camera's p."""
    U, h, others = g.U, g.h, g.others
    if form == "paper":
        diffs = forward_differences(w1 * p + w2 * m, g.ref_index, h, others)
    elif form == "relative":
        diffs = relative_differences(p, g.ref_index, h, others, w1, m, w2)
    else:
        raise MtsError(f"gradient form must be 'paper' or 'relative', got {form!r}")
    valid = np.all(np.isfinite(p[:, list(g.used)]), axis=1)  # relative maps NaN p to 0
    diffs = np.where(valid[:, None], diffs, np.nan)
    est = least_squares_gradient(U, np.where(valid[:, None], diffs, 0.0))
    grad = np.where(valid[:, None], np.atleast_2d(est.grad_f), np.nan)
    residual = np.where(valid, np.atleast_1d(est.residual), np.nan)
    return grad, residual, diffs


def _truth_columns(
    data: TrialData, config: ReplayConfig, g: ArrayGeometry, p: NDArray[np.float64]
) -> dict[str, NDArray[Any]]:
    """The array's estimate of grad p (the setting's form with w1 = 1, w2 = 0) scored
    against the true gradient: angle, length ratio (the relative form estimates
    grad p / p_ref, so the truth is scaled alike) and the noise floor (the angle between
    the true gradients at the two step sizes)."""
    if data.grad_true is None:
        return {}
    true, fine = data.grad_true[:, 0], data.grad_true[:, 1]
    est, _, _ = _gradients(config.gradient, g, p, np.zeros_like(p), 1.0, 0.0)
    scaled = true
    if config.gradient == "relative":
        p_ref = p[:, g.ref_index]
        scaled = true / np.where(p_ref > 0, p_ref, np.nan)[:, None]
    return {
        "grad_true_x": true[:, 0],
        "grad_true_y": true[:, 1],
        "grad_true_z": true[:, 2],
        "angle_to_true_deg": angle_deg(est, true),
        "length_ratio_true": length_ratio(est, scaled),
        "true_noise_floor_deg": angle_deg(true, fine),
    }


def _subset_columns(
    config: ReplayConfig,
    g: ArrayGeometry,
    p: NDArray[np.float64],
    m: NDArray[np.float64],
    grad: NDArray[np.float64],
) -> dict[str, NDArray[Any]]:
    """With a camera subset: the angle between its gradient and the whole array's (same
    form and weights, same captures)."""
    if g.cameras is None:
        return {}
    return {"angle_to_full_deg": angle_deg(grad, _full_gradient(config, g, p, m, grad))}


def _full_gradient(
    config: ReplayConfig,
    g: ArrayGeometry,
    p: NDArray[np.float64],
    m: NDArray[np.float64],
    grad: NDArray[np.float64],
) -> NDArray[np.float64]:
    """The whole array's gradient (same form and weights): ``grad`` itself unless ``g``
    is a camera subset."""
    if g.cameras is None:
        return grad
    w1, w2 = float(config.w1), float(config.w2)  # type: ignore[arg-type]
    return _gradients(config.gradient, g.full(), p, m, w1, w2)[0]


def _estimator_columns(
    data: TrialData,
    config: ReplayConfig,
    g: ArrayGeometry,
    p: NDArray[np.float64],
    m: NDArray[np.float64],
    grad: NDArray[np.float64],
) -> dict[str, NDArray[Any]]:
    """A single-view estimator's direction, pitch and roll per step, and its angle to the
    whole array's gradient (same form and weights) and, where recorded, to the true one."""
    if data.est_dir is None:
        return {}
    full = _full_gradient(config, g, p, m, grad)
    out = {
        "est_x": data.est_dir[:, 0],
        "est_y": data.est_dir[:, 1],
        "est_z": data.est_dir[:, 2],
        "est_pitch": data.est_pitch_roll[:, 0],  # type: ignore[index]
        "est_roll": data.est_pitch_roll[:, 1],  # type: ignore[index]
        "est_angle_to_full_deg": angle_deg(data.est_dir, full),
    }
    if data.grad_true is not None:
        out["est_angle_to_true_deg"] = angle_deg(data.est_dir, data.grad_true[:, 0])
    return out


def _censor_note(config: ReplayConfig, found: tuple[int, str] | None, n: int) -> str:
    """Why a trial is censored, in one phrase."""
    if found is not None:  # the final move's view would lie past the recording
        return f"censored: stop at step {found[0]} ({found[1]}) needs the final move's view"
    return (
        f"censored: eps {config.eps:g}, p_max {config.p_max:g}, k_max {config.k_max} would "
        f"not have stopped within the {n} recorded steps"
    )


def _final_step(
    data: TrialData, config: ReplayConfig, found: tuple[int, str] | None, n: int
) -> tuple[int, str]:
    """The final view's step and the stop reason: the rule's first stop (one step later
    with the authors' final move); a recorded run the arm could not continue is scored at
    its last step with its reason; past the recorded end the trial is censored."""
    if data.method == "single-view":  # its own rule's stop, as recorded
        return n - 1, str(data.recorded.get("stop_reason") or "recorded end")
    if data.method in RECORDED_STOP:
        return n - 1, "recorded end"
    if found is not None:
        k = found[0] + (1 if config.final_move else 0)
        return (k, found[1]) if k < n else (n - 1, "censored")
    recorded = data.recorded.get("stop_reason")
    if recorded in ARM_STOPS:
        return n - 1, str(recorded)
    return n - 1, "censored"


@dataclass
class Evaluation:
    """One setting applied to one trial: per-step arrays and the trial's metrics."""

    steps: dict[str, NDArray[Any]]
    metrics: dict[str, Any]


def evaluate(data: TrialData, config: ReplayConfig, tau_index: int = 0) -> Evaluation:
    """Recompute f, the gradient, centring and stopping for one setting (no I/O)."""
    assumed = {**data.assumed, **config.assumed(data.recorded)}
    config = config.resolve(data.recorded)
    g = _geometry(data, config.geometry)
    p = data.p[:, :, tau_index]
    if config.moving_average:
        p = moving_average(p, config.window)
    m = manipulability(data, g) if config.w2 else np.zeros_like(p)
    if config.w2 and data.q is None:  # f = w1 p + w2 * 0: said, not silent
        assumed["m"] = "0 (no joint states of the rig's robot)"
    w1, w2 = float(config.w1), float(config.w2)  # type: ignore[arg-type]
    f = w1 * p + w2 * m
    grad, residual, diffs = _gradients(config.gradient, g, p, m, w1, w2)
    if data.from_log is not None:  # steps without images: the gradient as logged
        grad[data.from_log] = data.logged_grad[data.from_log]
    norms = np.linalg.norm(grad, axis=1)
    p_ref, f_ref = p[:, g.ref_index], f[:, g.ref_index]
    rule = config.rule()
    zero = np.all(diffs == 0, axis=1)
    windows = window_means(rule, norms)
    method = data.method
    found = None if method in RECORDED_STOP else first_stop(rule, norms, p_ref, zero, windows)
    stop_at, reason = _final_step(data, config, found, len(p_ref))
    angles = centring_angles_all(data.centroid, g.image_size, g.fov_deg, config.dead_band)
    if config.centring == "half":
        angles = angles / 2
    logged_dir = np.where(np.isnan(data.logged_grad), data.logged_delta, data.logged_grad)
    moved = np.linalg.norm(np.diff(data.position[: stop_at + 1], axis=0), axis=1).sum()
    stop = np.zeros(len(p_ref), bool)
    stop[stop_at] = reason != "censored"
    steps = {
        "t_ns": data.t_ns,
        "p_ref": p_ref,
        "f_ref": f_ref,
        "m_ref": m[:, g.ref_index],
        "grad_x": grad[:, 0],
        "grad_y": grad[:, 1],
        "grad_z": grad[:, 2],
        "grad_norm": norms,
        "residual": residual,
        "window_mean": windows,
        "stop": stop,
        "d_roll": angles[:, 0],
        "d_pitch": angles[:, 1],
        "logged_p_ref": data.logged_p_ref,
        "angle_to_logged_deg": angle_deg(grad, logged_dir),
        **_truth_columns(data, config, g, p),
        **_subset_columns(config, g, p, m, grad),
        **_estimator_columns(data, config, g, p, m, grad),
        "x": data.position[:, 0],
        "y": data.position[:, 1],
        "z": data.position[:, 2],
        **{f"p_{i}": p[:, i] for i in range(p.shape[1])},
    }
    p0, pn = float(p_ref[0]), float(p_ref[stop_at])
    metrics = {
        "trial": data.trial_id,
        "method": method,
        "steps": int(stop_at),
        "recorded_steps": len(p_ref) - 1,
        "p_0": p0,
        "p_N": pn,
        "delta_area_pct": delta_area_pct(p0, pn),
        "area_ratio": pn / p0 if p0 > 0 else math.nan,
        "f_N": float(f_ref[stop_at]),
        "path_length": float(moved),
        "stop_reason": reason,
        "gradient_form": config.gradient,
        "array": g.spec,
        "censored": reason == "censored",
        "dropped_captures": len(data.dropped),
        "assumed": ", ".join(f"{k} {v}" for k, v in assumed.items()),
        "angle_to_true_deg": _median(steps.get("angle_to_true_deg")),
        "angle_to_full_deg": _median(steps.get("angle_to_full_deg")),
        "est_angle_to_full_deg": _median(steps.get("est_angle_to_full_deg")),
        "est_angle_to_true_deg": _median(steps.get("est_angle_to_true_deg")),
        "notes": "; ".join(
            [
                *data.notes,
                *([_censor_note(config, found, len(p_ref))] if reason == "censored" else []),
            ]
        ),
    }
    # the trial's condition beside its metrics; a condition named like a metric keeps its
    # value under condition_<name> instead of replacing the metric
    metrics |= {(f"condition_{k}" if k in metrics else k): v for k, v in data.condition.items()}
    return Evaluation(steps, metrics)


def _median(x: NDArray[np.float64] | None) -> float:
    """Median of the finite values; NaN when there are none."""
    if x is None or not np.isfinite(x).any():
        return math.nan
    return float(np.median(x[np.isfinite(x)]))


def config_dict(config: ReplayConfig) -> dict[str, Any]:
    return asdict(config)


@dataclass
class BatchResult:
    """Replay of many trials: per-trial metrics, per-step rows, and the failures."""

    trials: list[dict[str, Any]]
    steps: list[dict[str, Any]]
    failed: list[dict[str, str]]


def _replay_one(args: tuple[TrialInput, RigProfile | None, ReplayConfig, bool]) -> Any:
    inp, rig, config, strict = args
    try:
        data = extract(inp, rig, config.segmenter, strict=strict, estimator=config.estimator)
    except MtsError as err:
        return failure(inp.path, "read", err)
    try:
        ev = evaluate(data, config)
    except MtsError as err:
        return failure(inp.path, "evaluate", err)
    n = len(ev.steps["t_ns"])
    rows = [
        {
            "trial": data.trial_id,
            "method": data.method,
            "step": k,
            **{key: _scalar(v[k]) for key, v in ev.steps.items()},
        }
        for k in range(n)
    ]
    return ev.metrics, rows


def failure(path: Any, stage: str, err: MtsError) -> dict[str, str]:
    """One failed trial: its recording, the stage that failed (read: reading and
    segmenting; evaluate: the method; sweep; rerun) and the error's one line."""
    return {"recording": str(path), "stage": stage, "error": located(path, err)}


def located(path: Any, err: MtsError) -> str:
    """The error's line, prefixed with the recording unless it already names it."""
    text = str(err)
    return text if str(path) in text else f"{path}: {text}"


def _scalar(v: Any) -> Any:
    return v.item() if hasattr(v, "item") else v


def replay_batch(
    inputs: list[TrialInput],
    rig: RigProfile | None,
    config: ReplayConfig,
    jobs: int = 1,
    dask: str | None = None,
    strict: bool = False,
    progress: Progress | None = None,
) -> BatchResult:
    """Replay every input (``rig`` None: each with its manifest's rig); a failing trial
    is listed and the others go on. ``strict``: a dropped capture fails its trial."""
    out = BatchResult([], [], [])
    tasks = [(i, rig, config, strict) for i in inputs]
    where: dict[str, str] = {}
    for inp, res in zip(
        inputs, parallel_map(_replay_one, tasks, jobs, dask, progress), strict=True
    ):
        if isinstance(res, dict):
            out.failed.append(res)
            continue
        tid = str(res[0]["trial"])
        if tid in where:  # two recordings under one id would be merged in every table
            raise MtsError(
                f"trial id {tid!r} is both {where[tid]} and {inp.path}: give them distinct "
                "trial_id values (in a manifest), or replay them apart"
            )
        where[tid] = str(inp.path)
        out.trials.append(res[0])
        out.steps += res[1]
    return out
