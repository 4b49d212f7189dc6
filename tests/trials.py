"""Model trials made by the tests (random images, a straight trajectory, logged values),
and replay's extracted trials of exactly linear p."""

from dataclasses import replace

import numpy as np

from mts_eval.geometry import get_geometry
from mts_eval.kinematics import HOME_Q, default_robot
from mts_eval.model import CameraImage, GroundTruth, LoggedValues, Step, Trial
from mts_eval.replay import TrialData

T0 = 1_600_000_000_123_456_789


def make_trial(
    n_steps=3, size=(32, 24), seed=0, depth=False, labels=True, method="3dmts", dt_ns=50_000_000
):
    rng = np.random.default_rng(seed)
    geom = get_geometry("harvey-2019")
    robot = default_robot()
    pose0 = robot.frame_pose(HOME_Q)
    w, h = size
    steps = []
    for k in range(n_steps):
        t = T0 + k * dt_ns
        pose = pose0.copy()
        pose[:3, 3] += [0.01 * k, 0.002 * k, -0.001 * k]
        q = HOME_Q + 0.01 * k
        imgs = tuple(
            CameraImage(
                i,
                rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
                t,
                rng.uniform(0.2, 1.0, (h, w)).astype(np.float32)
                if depth and i == geom.ref_index
                else None,
            )
            for i in range(geom.n_cameras)
        )
        gt = (
            GroundTruth(
                {i: rng.integers(0, 3, (h, w), dtype=np.uint8) for i in range(geom.n_cameras)}
            )
            if labels
            else None
        )
        p = rng.uniform(0, 0.3, geom.n_cameras)
        lv = LoggedValues(
            pixel_sizes=p,
            pixel_sizes_unfiltered=p,
            p_ref=float(p[4]),
            centre_x=rng.uniform(0, w, 9),
            centre_y=rng.uniform(0, h, 9),
            gradient=rng.normal(size=3),
            pose_delta=rng.normal(size=3) * 1e-3,
        )
        steps.append(Step(k, t, imgs, pose, robot.joint_names, q, lv, gt))
    return Trial(f"trial-{seed}", method, tuple(steps), {"theta": 45.0}, "", "harvey-2019")


def authors_fields(trial):
    """The fields of an authors' trial file (.mat / .pickle) holding ``trial``."""
    n = len(trial.steps)
    poses = np.array([np.r_[s.ee_pose[:3, 3], 0, 0, 0, 1] for s in trial.steps])
    imgs = np.empty((9, n), dtype=object)
    for k, s in enumerate(trial.steps):
        for i in range(9):
            imgs[i, k] = s.image(i).rgb[..., ::-1].copy()
    return {
        "count": n,
        "ref_pixel_size": np.linspace(0.1, 0.2, n),
        "ee_pose": poses,
        "gradient": np.ones((n, 3)),
        "pose_deltas": np.zeros((n, 3)),
        "images": imgs,
        "end_image": imgs[4, -1],
        "weights": np.array([0.8, 0.2]),
        "occlusion_angle": 45.0,
    }


def linear_p(g_per_step, a=0.2, geometry="harvey-2019"):
    """(steps, cameras, 1) p exactly linear in the camera offset at each step,
    p_i = a + g_k . v_i: the paper form's gradient at step k is g_k."""
    g = np.atleast_2d(np.asarray(g_per_step, float))
    return (a + g @ get_geometry(geometry).offsets.T)[:, :, None]


def trial_data(p, geometry="harvey-2019", method="3dmts", **fields):
    """Replay's TrialData of per-step p (steps, cameras, 1), the arm moving 1 cm along x
    per step; ``fields`` set any other of its fields."""
    n = p.shape[0]
    nan3 = np.full((n, 3), np.nan)
    position = np.zeros((n, 3))
    position[:, 0] = 0.01 * np.arange(n)
    base = TrialData(
        "t", method, {}, "", get_geometry(geometry), np.arange(n, dtype=np.int64), p, None,
        np.full((n, 2), np.nan), np.full((n, 2), np.nan), position, np.full(n, np.nan),
        nan3.copy(), nan3.copy(),
    )  # fmt: skip
    return replace(base, **fields)
