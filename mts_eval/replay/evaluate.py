"""One setting applied to one extracted trial: f, the gradient (the chosen form), centring,
the stopping rule and the trial's metrics, as pure arithmetic on its arrays (no I/O)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mts_eval.errors import MtsError
from mts_eval.geometry import ArrayGeometry, get_geometry
from mts_eval.kinematics import default_robot
from mts_eval.method import (
    angle_deg,
    centring_angles_all,
    delta_area_pct,
    first_stop,
    length_ratio,
    moving_average,
    undecided_step,
    window_means,
)
from mts_eval.method.gradient import GRADIENT_FORMS, estimate_gradient
from mts_eval.replay.config import ARM_STOPS, RECORDED_STOP, ReplayConfig
from mts_eval.replay.extract import TrialData


def manipulability(data: TrialData, geometry: ArrayGeometry) -> NDArray[np.float64]:
    """m at every camera offset of ``geometry`` for every step (IK from the recorded
    joints, Algorithm 1 line 5), cached per geometry; zeros, with a note, without joints.
    Camera poses the arm cannot reach score m = 0, as in the simulator."""
    key = f"{geometry.name}:{geometry.offsets.tobytes().hex()}"
    if key not in data.m_cache:
        if data.q is None:
            data.notes.append("m = 0 at every step: its joint vector is missing")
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


def _gradients(
    form: str | None,
    g: ArrayGeometry,
    p: NDArray[np.float64],
    m: NDArray[np.float64],
    w1: float,
    w2: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Per step: grad_f (eq. 8, in ``form``), its residual, and the differences; NaN rows
    where a step lacks a camera's p. All steps at once: ``method.estimate_gradient``
    takes the steps as a batch axis."""
    if form not in GRADIENT_FORMS:
        raise MtsError(f"gradient form must be 'paper' or 'relative', got {form!r}")
    valid = np.all(np.isfinite(p[:, list(g.used)]), axis=1)
    whole = np.where(valid[:, None], p, 0.0)  # a row with a NaN p is solved as zeros, then NaN
    est = estimate_gradient(g.offsets, g.ref_index, whole, m, w1, w2, form, g.cameras)  # type: ignore[arg-type]
    diffs = np.where(valid[:, None], est.differences, np.nan)
    grad = np.where(valid[:, None], np.atleast_2d(est.grad_f), np.nan)
    residual = np.where(valid, np.atleast_1d(est.residual), np.nan)
    return grad, residual, diffs


def _truth_cached(
    data: TrialData, config: ReplayConfig, g: ArrayGeometry, p: NDArray[np.float64], tau: int
) -> dict[str, NDArray[Any]]:
    """``_truth_columns``, kept per trial for what they depend on (the gradient form, the
    geometry, the threshold and the filter of p; not the weights): a sweep's weights at
    one threshold score the same estimate of grad p against the truth."""
    window = config.window if config.moving_average else 0
    key = (config.gradient, g.spec, g.offsets.tobytes(), g.cameras, tau, window)
    if key not in data.truth_cache:
        data.truth_cache[key] = _truth_columns(data, config, g, p)
    return data.truth_cache[key]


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


def _censor_note(
    config: ReplayConfig,
    found: tuple[int, str] | None,
    n: int,
    unknown: list[int],
    blind: int | None = None,
    method: str = "3dmts",
) -> str:
    """Why a trial is censored, in one phrase."""
    if unknown:
        return f"censored: f (p or m) is not known (NaN) at step {unknown[0]}"
    if method == "naive" and n == 1:  # ``_final_step``: its view after the move is missing
        return (
            "censored: one capture: the naive trial's view after its move is not recorded "
            "(scored, its delta-A would be 0)"
        )
    if blind is not None:
        return (
            f"censored: the stopping rule cannot decide at step {blind} (p_ref or a |grad f| "
            "of its window is not known): it may have stopped there"
        )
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
    if data.method == "naive" and n == 1 and data.recorded.get("stop_reason") != "no_target":
        return 0, "censored"  # it moved (or may have), and its view after the move is missing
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
    p_measured = p if data.p_measured is None else data.p_measured
    if config.moving_average:  # the controller's p; the trial is scored on the images'
        if data.p_measured is not None:
            raise MtsError(
                "the moving average would filter p twice: the logged pixel sizes are the "
                "controller's filtered ones already"
            )
        p = moving_average(p, config.window)
    m = manipulability(data, g) if config.w2 else np.zeros_like(p)
    if config.w2 and data.q is None:  # f = w1 p + w2 * 0: said, not silent
        assumed["m"] = "0 (the joint states lack the rig's robot's joints)"
    elif config.w2 and data.robot_assumed:  # m(q) of a robot the rig did not name
        assumed["robot"] = "the shipped UR5-on-lift for m(q) (the rig profile names no urdf)"
    # steps where a camera pose is out of the arm's reach, scored m = 0 there (w2 > 0)
    unreachable = int(np.any(m == 0, axis=1).sum()) if config.w2 and data.q is not None else 0
    w1, w2 = float(config.w1), float(config.w2)  # type: ignore[arg-type]
    f = w1 * p + w2 * m
    grad, residual, diffs = _gradients(config.gradient, g, p, m, w1, w2)
    if data.from_log is not None:  # steps without images: the gradient as logged
        grad[data.from_log] = data.logged_grad[data.from_log]
    norms = np.linalg.norm(grad, axis=1)
    p_ref, f_ref = p[:, g.ref_index], f[:, g.ref_index]
    p_score = p_measured[:, g.ref_index]  # what the images show: p_0, p_N, delta-A, f_N
    filtered = data.p_measured is not None or config.moving_average
    f_score = w1 * p_score + w2 * m[:, g.ref_index]
    windows = window_means(config.rule(), norms)
    stop_at, reason, censored_because = _stop(data, config, norms, p_ref, diffs, windows, f_score)
    method = data.method
    angles = centring_angles_all(data.centroid, data.ref_size, g.fov_deg, config.dead_band)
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
        # m is computed only where it weighs (w2 > 0); else it is not known, not 0
        "m_ref": m[:, g.ref_index] if config.w2 else np.full(len(p_ref), np.nan),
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
        **({"p_ref_measured": p_score} if filtered else {}),
        "angle_to_logged_deg": angle_deg(grad, logged_dir),
        **_truth_cached(data, config, g, p, tau_index),
        **_subset_columns(config, g, p, m, grad),
        **_estimator_columns(data, config, g, p, m, grad),
        "x": data.position[:, 0],
        "y": data.position[:, 1],
        "z": data.position[:, 2],
        **{f"p_{i}": p[:, i] for i in range(p.shape[1])},
    }
    p0, pn = float(p_score[0]), float(p_score[stop_at])
    metrics = {
        "trial": data.trial_id,
        "method": method,
        "steps": int(stop_at),
        "recorded_steps": len(p_ref) - 1,
        "p_0": p0,
        "p_N": pn,
        "delta_area_pct": delta_area_pct(p0, pn),
        "area_ratio": pn / p0 if p0 > 0 else math.nan,
        "f_N": float(f_score[stop_at]),
        "f_w1": w1,  # the weights of this f (a trial's condition w1, w2 are its run's)
        "f_w2": w2,
        "path_length": float(moved),
        "stop_reason": reason,
        # the eps rule stopped a trial whose |grad f| never exceeded eps: the stop is the
        # window's length, not a gradient that fell (eps above this form's scale)
        "eps_above_gradient": bool(
            reason == "gradient" and np.all(norms[: stop_at + 1] <= config.eps)
        ),
        "gradient_form": config.gradient,
        "array": g.spec,
        "censored": reason == "censored",
        **_reading_counts(data),
        "unreachable_steps": unreachable,
        "p_source": data.p_source
        + (", moving average for the gradient and stop" if config.moving_average else ""),
        "offset_error_mm": offset_error_mm(data.camera_offsets, g),
        "fk_error_mm": data.fk_error_mm,
        "assumed": ", ".join(f"{k} {v}" for k, v in assumed.items()),
        "angle_to_true_deg": _median(steps.get("angle_to_true_deg")),
        "angle_to_full_deg": _median(steps.get("angle_to_full_deg")),
        "est_angle_to_full_deg": _median(steps.get("est_angle_to_full_deg")),
        "est_angle_to_true_deg": _median(steps.get("est_angle_to_true_deg")),
        "notes": "; ".join([*data.notes, *censored_because]),
    }
    # the trial's condition beside its metrics; a condition named like a metric keeps its
    # value under condition_<name> instead of replacing the metric
    metrics |= {(f"condition_{k}" if k in metrics else k): v for k, v in data.condition.items()}
    return Evaluation(steps, metrics)


def _stop(
    data: TrialData,
    config: ReplayConfig,
    norms: NDArray[np.float64],
    p_ref: NDArray[np.float64],
    diffs: NDArray[np.float64],
    windows: NDArray[np.float64],
    f_score: NDArray[np.float64],
) -> tuple[int, str, list[str]]:
    """The final step N, the stop reason and, for a censored trial, why: the rule's first
    stop (the paper's eps window and p_max, k_max, all differences 0), unless the
    rule cannot decide at a step (censored) or f of the first or final view is unknown."""
    rule, method, n = config.rule(), data.method, len(p_ref)
    zero = np.all(diffs == 0, axis=1)
    found = None if method in RECORDED_STOP else first_stop(rule, norms, p_ref, zero, windows)
    blind = None if method in RECORDED_STOP else undecided_step(rule, norms, p_ref, found)
    if blind is None:
        stop_at, reason = _final_step(data, config, found, n)
    else:  # the rule may have stopped at step ``blind``: whatever came after is not known
        stop_at, reason = n - 1, "censored"
    unknown = [k for k in (0, stop_at) if not np.isfinite(f_score[k])]
    if unknown:  # p (or m) of the first or final view is not known: it cannot be scored
        reason = "censored"
    if reason != "censored":
        return stop_at, reason, []
    return stop_at, reason, [_censor_note(config, found, n, unknown, blind, method)]


def _reading_counts(data: TrialData) -> dict[str, Any]:
    """What reading the trial counted, as trials.csv columns (each a warning of the
    report where it is not 0): dropped captures, pose or joints of another time, images
    of one colour, steps without logged values, unstamped messages, extra logged values,
    changed static transforms, repeated tf or joint stamps, cameras of a mixed source,
    late logged values, the sync tolerance over the frame period, the cameras' clock offset
    and MCAP chunks read without a CRC."""
    return {
        "dropped_captures": len(data.dropped),
        "far_samples": len(data.far),
        "uniform_images": sum(data.uniform.values()),
        "unlogged_steps": data.unlogged,
        "unstamped_messages": data.unstamped,
        "extra_logged": data.extra_logged,
        "static_changes": data.static_changes,
        "repeated_stamps": data.repeated_stamps,
        "mixed_source_cameras": data.mixed_sources,
        "logged_late_steps": data.logged_late,
        "sync_tolerance_share": data.tolerance_share,
        "clock_offset_s": data.clock_offset_s,
        "unverified_chunks": data.unverified_chunks,
    }


def offset_error_mm(recorded: dict[int, tuple[float, float, float]], g: ArrayGeometry) -> float:
    """The largest ``g.offset_errors_mm``; NaN when the recording places none of the
    cameras ``g`` uses."""
    errors = g.offset_errors_mm(recorded)
    return max(errors.values()) if errors else math.nan


def _median(x: NDArray[np.float64] | None) -> float:
    """Median of the finite values; NaN when there are none."""
    if x is None or not np.isfinite(x).any():
        return math.nan
    return float(np.median(x[np.isfinite(x)]))
