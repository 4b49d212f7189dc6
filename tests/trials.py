"""Model trials made by the tests (random images, a straight trajectory, logged values)."""

import numpy as np

from mts_eval.geometry import get_geometry
from mts_eval.kinematics import HOME_Q, default_robot
from mts_eval.model import CameraImage, GroundTruth, LoggedValues, Step, Trial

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
