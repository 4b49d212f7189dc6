"""Import figures: trial import throughput against reading the raw bytes with rosbags."""

from __future__ import annotations

import tempfile
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader

from mts_eval.bench.common import Figures, figure, interleaved_best
from mts_eval.geometry import get_geometry
from mts_eval.importers import crc, get_rig, open_trial, zerocopy
from mts_eval.importers.rosbags_reader import typestore_of
from mts_eval.kinematics import HOME_Q, default_robot
from mts_eval.model import CameraImage, Step, Trial
from mts_eval.sim.recorder import write_trial
from mts_eval.sim.render import render
from mts_eval.sim.scene import make_scene

N_STEPS = 120  # 1080 images, 163 MB of pixels


def bench_trial(n_steps: int = N_STEPS, size: int = 224) -> Trial:
    """A 9-camera trial on a straight path; each step holds the nine simulated views of a
    pepper behind a leaf (rendered once, so the colour statistics are those of real use)."""
    robot = default_robot()
    pose0 = robot.frame_pose(HOME_Q)
    geom = get_geometry("harvey-2019")
    scene = make_scene((0.0, 0.0), (0.0, 0.03), 30.0, seed=5)
    rng = np.random.default_rng(0)
    views = []
    for v in geom.offsets:
        cam = pose0.copy()
        cam[:3, 3] += pose0[:3, :3] @ v
        views.append(render(scene, cam, size, size, geom.fov_deg, rng)[0])
    steps = []
    for k in range(n_steps):
        t = 1_700_000_000_000_000_000 + k * 50_000_000
        pose = pose0.copy()
        pose[:3, 3] += 0.001 * k
        imgs = tuple(CameraImage(i, views[i], t) for i in range(9))
        steps.append(Step(k, t, imgs, pose, robot.joint_names, HOME_Q))
    return Trial("bench", "3dmts", tuple(steps))


def _raw_read(path: Path) -> None:
    with AnyReader([path]) as reader:
        for _ in reader.messages():
            pass


def _rosbags_plain(path: Path) -> None:
    """What a user would write with rosbags alone: AnyReader, deserialise every message
    (``deserialize_ros1``/``deserialize_cdr`` via ``reader.deserialize``), and a numpy view
    of each image."""
    import numpy as np

    with AnyReader([path]) as reader:
        for conn, _, raw in reader.messages():
            msg: Any = reader.deserialize(raw, conn.msgtype)
            if conn.msgtype.endswith("/Image"):
                np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.width, -1)


def cold() -> None:
    """Forget the typestores parsed so far: each timed run pays for its own, as the raw
    read (a fresh AnyReader) does."""
    typestore_of.cache_clear()


def _import(path: Path) -> None:
    cold()
    src = open_trial(path, get_rig("harvey-2019"))
    for _ in src.steps():
        pass
    src.close()


def _import_unverified(path: Path) -> None:
    zerocopy.VERIFY_CRC = False
    try:
        _import(path)
    finally:
        zerocopy.VERIFY_CRC = True


def _import_inline(path: Path) -> None:
    """The import checking each chunk as it is opened (where numba is not loaded)."""
    checker, crc.checker = crc.checker, lambda *a: None
    try:
        _import(path)
    finally:
        crc.checker = checker


def _crc_cost(path: Path) -> tuple[float, float]:
    """Import time with chunk CRCs checked over that without: checked ahead on the worker
    thread (numba is loaded here), and checked in line."""
    t = interleaved_best(
        {
            "crc": (lambda: _import(path), 1),
            "inline": (lambda: _import_inline(path), 1),
            "none": (lambda: _import_unverified(path), 1),
        },
        3,
    )
    return t["crc"] / t["none"], t["inline"] / t["none"]


def run() -> Figures:
    rig, geom = get_rig("harvey-2019"), get_geometry("harvey-2019")
    trial = bench_trial()
    out: Figures = {}
    with tempfile.TemporaryDirectory() as tmp:
        for key, fmt, name in (
            ("import_ros1_vs_raw", "ros1", "t.bag"),
            ("import_mcap_vs_raw", "ros2-mcap", "t2"),
        ):
            path = write_trial(Path(tmp) / name, fmt, trial, rig, geom, {})
            t = interleaved_best(
                {
                    "raw": (partial(_raw_read, path), 1),
                    "imp": (partial(_import, path), 1),
                    "plain": (partial(_rosbags_plain, path), 1),
                },
                3,
            )
            raw, imp = t["raw"], t["imp"]
            out[key] = figure(raw / imp, "ratio", ">= 0.7")
            # captures/s of our import over rosbags alone (deserialising, images as arrays)
            vs = key.replace("_vs_raw", "_vs_rosbags")
            out[vs] = figure(t["plain"] / imp, "ratio", ">= 2")
            if fmt == "ros2-mcap":  # the chunk CRC pass: import with it / without it
                ahead, inline = _crc_cost(path)
                out["import_mcap_crc_cost"] = figure(ahead, "x", "<= 1.1")
                out["import_mcap_crc_cost_inline"] = figure(inline, "x", "none set")
            out[key.replace("_vs_raw", "_captures_per_s")] = figure(
                N_STEPS / imp, "captures/s", "none set"
            )
    return out
