"""Closed-loop 3DMTS (Algorithm 1) and the naive RGB-D baseline, on the simulated rig.

Each controller measures at the current pose, decides, moves (IK on the default robot,
refusing poses outside the reachable workspace) and returns the model Steps it saw, with
the values it used logged exactly as the real controller published them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mts_eval.errors import MtsError
from mts_eval.geometry import ArrayGeometry
from mts_eval.kinematics import Robot
from mts_eval.method import (
    MovingAverage,
    StoppingRule,
    ascent_step,
    centring_angles,
    estimate_gradient,
    objective,
)
from mts_eval.model import CameraImage, GroundTruth, LoggedValues, Step
from mts_eval.segment import Segmenter
from mts_eval.segment.base import require_shares
from mts_eval.sim.render import render
from mts_eval.sim.truth import TRUTH_H, TRUTH_H_FINE, true_gradient

STEP_NS = 500_000_000  # simulated time between captures


@dataclass(frozen=True)
class ControllerParams:
    """Everything a 3DMTS or naive run depends on (stored with the trial)."""

    w1: float = 1.0
    w2: float = 0.0
    alpha: float = 0.001
    sigma: float = 0.0  # Gaussian noise added to each measured p (the authors' sim)
    gradient: str = "relative"
    eps: float = 1.5
    p_max: float = 0.4
    k_max: int = 125
    queue_init: float | None = 50.0
    moving_average: bool = False
    dead_band: float = 0.01
    standoff: float = 0.15  # naive: stop short of the target point (code: 0.10-0.15 m)
    # The authors' loop options (docs/authors-experiment.md); defaults are our own loop.
    centring: str = "full"  # or "half": half the angle implied by the centroid offset
    naive_move: str = "standoff"  # or "axis": to (x, y, z - standoff) of the depth point
    noise: str = "clipped"  # or "authors": unclipped, skipped when p_ref = 0
    final_move: bool = False  # one more move after the measurement that triggers the stop
    truth_h: float = TRUTH_H  # true gradient step sizes (metres); 0 = no true gradient
    truth_h_fine: float = TRUTH_H_FINE
    # single-view: the estimator spec, and the length of each step along its direction
    estimator: str | None = None
    step_length: float = 0.01

    def __post_init__(self) -> None:
        for name, allowed in LOOP_OPTIONS.items():
            if getattr(self, name) not in allowed:
                raise MtsError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        if self.truth_h < 0 or self.truth_h_fine < 0:
            raise MtsError(f"true-gradient step sizes must be >= 0, got {self.truth_h}")

    def rule(self) -> StoppingRule:
        return StoppingRule(
            self.eps, self.p_max, self.k_max, 5, self.queue_init, stop_on_zero_differences=True
        )


LOOP_OPTIONS = {
    "centring": ("full", "half"),
    "naive_move": ("standoff", "axis"),
    "noise": ("clipped", "authors"),
}


def measured_p(
    p_true: NDArray[np.float64], params: ControllerParams, ref: int, rng: np.random.Generator
) -> NDArray[np.float64]:
    """p as the controller measures it: N(0, sigma) added to every camera's p, clipped to
    [0, 1] (``noise="clipped"``), or unclipped and skipped when p_ref = 0 (the authors')."""
    if params.sigma <= 0:
        return p_true
    noisy = p_true + rng.normal(0, params.sigma, p_true.shape)
    if params.noise == "authors":
        return noisy if p_true[ref] > 0 else p_true
    return np.clip(noisy, 0, 1)


def _rot(axis: int, angle: float) -> NDArray[np.float64]:
    c, s = math.cos(angle), math.sin(angle)
    R = np.eye(3)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


class SimRig:
    """The simulated array on the robot: renders all cameras at a pose."""

    def __init__(
        self,
        scene: dict[str, Any],
        geometry: ArrayGeometry,
        robot: Robot,
        segmenter: Segmenter,
        seed: int,
    ) -> None:
        self.scene, self.geometry, self.robot, self.segmenter = scene, geometry, robot, segmenter
        self.rng = np.random.default_rng(seed)

    def capture(
        self,
        k: int,
        t_ns: int,
        pose: NDArray[np.float64],
        q: NDArray[np.float64],
        depth: bool = False,
        truth_h: tuple[float, float] | None = None,
    ) -> tuple[Step, list[Any]]:
        """Step k: nine renders at ``pose``; returns the Step (no logged values yet) and
        each camera's segmentation. ``truth_h`` = (h, h_fine): also the true gradient."""
        w, h = self.geometry.image_size
        images, labels, segs = [], {}, []
        for i, v in enumerate(self.geometry.offsets):
            cam = pose.copy()
            cam[:3, 3] = pose[:3, 3] + pose[:3, :3] @ v
            rgb, lab, dep = render(self.scene, cam, w, h, self.geometry.fov_deg, self.rng)
            ref = i == self.geometry.ref_index
            images.append(CameraImage(i, rgb, t_ns, dep if depth and ref else None))
            labels[i] = lab
            segs.append(self.segmenter.segment(rgb, lab))
        shares = np.array([sg.p for sg in segs])
        require_shares(shares, self.segmenter, f"step {k}", range(len(segs)))
        step = Step(
            k,
            t_ns,
            tuple(images),
            pose,
            self.robot.joint_names,
            q,
            None,
            GroundTruth(
                labels,
                self.scene,
                true_gradient(self.scene, pose, self.geometry, *truth_h) if truth_h else None,
            ),
        )
        return step, segs


def _with_logged(step: Step, logged: LoggedValues) -> Step:
    return Step(
        step.index,
        step.t_ns,
        step.images,
        step.ee_pose,
        step.joint_names,
        step.joint_positions,
        logged,
        step.ground_truth,
    )


def _move(robot: Robot, q: NDArray[np.float64], target: NDArray[np.float64]):
    """IK to ``target``; None when the pose is outside the reachable workspace."""
    res = robot.ik(target, q, tol=1e-7, max_iter=100)
    return res.q if res.converged else None


def run_3dmts(
    rig: SimRig,
    pose: NDArray[np.float64],
    q: NDArray[np.float64],
    t0: int,
    params: ControllerParams,
) -> tuple[list[Step], str]:
    """Algorithm 1 closed loop; returns the steps and the stop reason."""
    g, rule = rig.geometry, params.rule()
    filt = MovingAverage.start(g.n_cameras)
    norms: list[float] = []
    steps: list[Step] = []
    truth = (params.truth_h, params.truth_h_fine) if params.truth_h > 0 else None
    final, reason = False, "k_max"  # final: after the authors' extra move, the last capture
    for k in range(params.k_max + 2):
        step, segs = rig.capture(k, t0 + k * STEP_NS, pose, q, truth_h=truth)
        p_true = np.array([s.p for s in segs])
        p_measured = measured_p(p_true, params, g.ref_index, rig.rng)
        p = p_measured
        if params.moving_average:
            filt, p = filt.push(p_measured)
        m = (
            rig.robot.camera_manipulabilities(q, g.offsets, unreachable="zero")
            if params.w2
            else np.zeros(len(p))
        )
        est = estimate_gradient(
            g.offsets,
            g.ref_index,
            p,
            m,
            params.w1,
            params.w2,
            params.gradient,  # type: ignore[arg-type]  # checked by ControllerParams
            g.cameras,
        )
        norms.append(est.norm)
        p_ref = float(p[g.ref_index])
        decision = rule.decide(norms, p_ref, bool(np.all(est.differences == 0)))
        centroid = segs[g.ref_index].centroid
        d_roll, d_pitch = centring_angles(centroid, g.image_size, g.fov_deg, params.dead_band)
        if params.centring == "half":
            d_roll, d_pitch = d_roll / 2, d_pitch / 2
        delta = ascent_step(np.zeros(3), est.grad_f, params.alpha)
        moves = not (final or (decision.stop and not params.final_move))
        centres = [s.centroid or (math.nan, math.nan) for s in segs]
        logged = LoggedValues(
            pixel_sizes=p,
            pixel_sizes_unfiltered=p_measured,  # as the rig logs them: before the filter
            p_ref=p_ref,
            centre_x=np.array([c[0] for c in centres]),
            centre_y=np.array([c[1] for c in centres]),
            gradient=est.grad_f,
            pose_delta=delta if moves else np.zeros(3),
            manipulability=m,
        )
        steps.append(_with_logged(step, logged))
        if final:
            return steps, reason
        if decision.stop:
            reason = str(decision.reason)
            if not params.final_move:
                return steps, reason
            final = True
        moved = _step(rig.robot, pose, q, delta, d_roll, d_pitch)
        if moved is None:  # an extra final move out of reach leaves the stop's reason
            return steps, reason if final else "unreachable"
        pose, q = moved
    return steps, reason


def _step(
    robot: Robot,
    pose: NDArray[np.float64],
    q: NDArray[np.float64],
    delta: NDArray[np.float64],
    d_roll: float,
    d_pitch: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """Translate by ``delta`` (camera frame) and rotate by the centring angles; the new
    pose and joints, or None when it is out of reach."""
    new = pose.copy()
    new[:3, 3] = pose[:3, 3] + pose[:3, :3] @ delta
    new[:3, :3] = pose[:3, :3] @ _rot(1, d_roll) @ _rot(0, -d_pitch)
    q_new = _move(robot, q, new)
    return None if q_new is None else (robot.frame_pose(q_new), q_new)


def run_naive(
    rig: SimRig,
    pose: NDArray[np.float64],
    q: NDArray[np.float64],
    t0: int,
    params: ControllerParams,
) -> tuple[list[Step], str]:
    """Segment the reference view, take the depth at the target centre, move straight
    toward it, stopping ``standoff`` short, with no rotation; measure again."""
    g = rig.geometry
    start, segs = rig.capture(0, t0, pose, q, depth=True)
    ref = segs[g.ref_index]
    p_start = np.array([s.p for s in segs])
    steps = [_with_logged(start, LoggedValues(p_ref=ref.p, pixel_sizes=p_start))]
    if ref.centroid is None:
        return steps, "no_target"
    w, h = g.image_size
    cx, cy = ref.centroid
    depth = start.image(g.ref_index).depth
    assert depth is not None  # captured with depth=True
    z = float(depth[min(int(cy), h - 1), min(int(cx), w - 1)])
    fx, fy = g.focal_px
    point = np.array([(cx - w / 2) / fx * z, (cy - h / 2) / fy * z, z])
    move = naive_move(point, params)
    for frac in (1.0, 0.75, 0.5, 0.25, 0.0):  # stay inside the reachable workspace
        new = pose.copy()
        new[:3, 3] = pose[:3, 3] + pose[:3, :3] @ (move * frac)
        q_new = _move(rig.robot, q, new) if frac else q
        if q_new is not None:
            break
    end, segs = rig.capture(1, t0 + STEP_NS, rig.robot.frame_pose(q_new), q_new, depth=True)
    p_end = segs[g.ref_index].p
    steps.append(
        _with_logged(
            end,
            LoggedValues(
                p_ref=p_end,
                pixel_sizes=np.array([s.p for s in segs]),
                pose_delta=move * frac,
            ),
        )
    )
    return steps, "moved" if frac == 1.0 else f"moved {frac:.0%} (workspace)"


def run_single_view(
    rig: SimRig,
    pose: NDArray[np.float64],
    q: NDArray[np.float64],
    t0: int,
    params: ControllerParams,
    estimator: Any,
) -> tuple[list[Step], str]:
    """The 3DMTS loop on the reference camera alone: each step moves ``step_length`` along
    the estimator's unit direction (eq. 9 with a fixed step), centred by the estimator's
    pitch and roll (else by the reference mask's centroid). Without |grad f| there is no
    eps rule: it stops at p_max, after k_max steps, when p_ref has not passed its best of
    the earlier steps for 5 steps (``no_gain``), or when the estimator gives no direction."""
    g = rig.geometry
    steps: list[Step] = []
    truth = (params.truth_h, params.truth_h_fine) if params.truth_h > 0 else None
    best, since_best = -math.inf, 0
    for k in range(params.k_max + 1):
        step, segs = rig.capture(k, t0 + k * STEP_NS, pose, q, truth_h=truth)
        p_true = np.array([s.p for s in segs])
        p = measured_p(p_true, params, g.ref_index, rig.rng)  # logged as 3DMTS logs them
        p_ref = float(p[g.ref_index])
        est = estimator.estimate(step.image(g.ref_index).rgb)
        if est.pitch is not None and est.roll is not None:
            if not (math.isfinite(est.pitch) and math.isfinite(est.roll)):
                raise MtsError(
                    f"{estimator.spec}: step {k}: pitch {est.pitch:g}, roll {est.roll:g}: "
                    "not finite, so the centring move is not known"
                )
            d_roll, d_pitch = est.roll, est.pitch
        else:
            c = segs[g.ref_index].centroid
            d_roll, d_pitch = centring_angles(c, g.image_size, g.fov_deg, params.dead_band)
        since_best = 0 if p_ref > best else since_best + 1
        best = max(best, p_ref)
        reason = _single_view_stop(p_ref, since_best, est.direction, k, params)
        delta = np.zeros(3) if reason else params.step_length * np.asarray(est.direction)
        logged = LoggedValues(
            pixel_sizes=p,
            pixel_sizes_unfiltered=p,  # it does not filter
            p_ref=p_ref,
            gradient=np.asarray(est.direction),  # the direction it moved along (unit)
            pose_delta=delta,
        )
        steps.append(_with_logged(step, logged))
        if reason:
            return steps, reason
        moved = _step(rig.robot, pose, q, delta, d_roll, d_pitch)
        if moved is None:
            return steps, "unreachable"
        pose, q = moved
    return steps, "k_max"


def _single_view_stop(
    p_ref: float, since_best: int, direction: NDArray[np.float64], k: int, params: ControllerParams
) -> str | None:
    """Why the single-view loop stops at step k (None: it goes on), in this order."""
    if p_ref >= params.p_max:
        return "p_max"
    if since_best >= 5:
        return "no_gain"
    if not np.any(direction):
        return "no_direction"
    return "k_max" if k == params.k_max else None


def naive_move(point: NDArray[np.float64], params: ControllerParams) -> NDArray[np.float64]:
    """The naive baseline's translation (camera frame) toward the target's 3-D ``point``:
    along the ray, stopping ``standoff`` short (``"standoff"``), or to
    ``(x, y, z - standoff)`` so the target ends on the optical axis (``"axis"``, the
    authors' code)."""
    if params.naive_move == "axis":
        return point - np.array([0.0, 0.0, params.standoff])
    dist = float(np.linalg.norm(point))
    return point / dist * max(dist - params.standoff, 0.0)


def measured_p_ref(step: Step, ref_index: int) -> float:
    """The step's measured p_ref: before the moving average, when its controller had one
    (the trial's p_0, p_N and f_N); 0 when it logged none."""
    lv = step.logged
    if lv is not None and lv.pixel_sizes_unfiltered is not None:
        return float(lv.pixel_sizes_unfiltered[ref_index])
    return float(lv.p_ref) if lv is not None and lv.p_ref is not None else 0.0


def final_objective(steps: list[Step], params: ControllerParams, ref_index: int) -> float:
    """f_N = w1 p_N + w2 m_N at the last step (eq. 1)."""
    lv = steps[-1].logged
    p_n = measured_p_ref(steps[-1], ref_index)
    m = lv.manipulability if lv is not None else None
    m_n = float(m[ref_index]) if m is not None and m.size > ref_index else 0.0
    return float(objective(p_n, m_n, params.w1, params.w2))
