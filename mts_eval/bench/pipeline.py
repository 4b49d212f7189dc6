"""Simulator, replay and sweep figures, each against a reference measured in the same run."""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mts_eval.bench.common import Figures, best_of, figure, interleaved_best
from mts_eval.bench.imports import _raw_read, bench_trial, cold
from mts_eval.geometry import get_geometry
from mts_eval.importers import TrialInput, get_rig
from mts_eval.kinematics import HOME_Q, default_robot
from mts_eval.model import Step
from mts_eval.parallel import usable_cores
from mts_eval.replay import ReplayConfig, replay_batch
from mts_eval.sim.controllers import ControllerParams
from mts_eval.sim.recorder import write_trial
from mts_eval.sim.render import render
from mts_eval.sim.run import grid_specs, load_grid, simulate_trial
from mts_eval.sim.scene import make_scene
from mts_eval.sweep import parse_sweep_grid, run_sweep

SEG = "rotated-hsv-gaussian"


def _cold_then(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` after forgetting the parsed typestores (each timed run pays for its
    own)."""
    cold()
    return fn(*args)


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def sim_figures() -> Figures:
    pose = default_robot().frame_pose(HOME_Q)
    scene = make_scene((0.0, 0.0), (0.0, 0.03), 45.0, seed=1)
    rng = np.random.default_rng(0)
    view = best_of(lambda: render(scene, pose, 224, 224, (60.0, 60.0), rng), 3, 30)
    grid = load_grid("table2")
    sample = grid_specs(grid, 8, seed=123)  # 8 scenes across the conditions, both methods
    no_truth = ControllerParams(truth_h=0.0)
    spent = without = 0.0
    for s in sample:  # with and without the true gradient, in turn
        for m in ("3dmts", "naive"):
            spent += _timed(lambda s=s, m=m: simulate_trial(s, m))
            without += _timed(lambda s=s, m=m: simulate_trial(s, m, base=no_truth))
    minutes = spent / len(sample) * grid["trials"] / 2 / 60  # --jobs 2, ideal split
    return {
        "sim_views_per_s": figure(1 / view, "views/s", "none set"),
        "sim_table2_minutes": figure(minutes, "min", "<= 8"),
        "sim_truth_cost": figure(spent / without, "x", "none set (with / without truth)"),
    }


DATASET_TRIALS = 4  # recordings of 40 captures each


def replay_figures() -> Figures:
    """Replay (and a sweep) of a 4-trial dataset against reading the same files' raw bytes
    with rosbags alone (in one process). The replay runs as the CLI's does, on the usable
    cores (``replay_jobs_speedup``: against one process on one thread); in one process,
    each capture's images segmented on as many threads (``replay_threads_speedup``); the
    sweep's cost is against the replay in one process on one thread. Each timed replay
    starts with no typestore parsed (``cold``); the trials after the first share the one
    their rig's definitions give, as in any batch."""
    rig, geom = get_rig("harvey-2019"), get_geometry("harvey-2019")
    trial = bench_trial(40)
    with tempfile.TemporaryDirectory() as tmp:
        paths = [
            write_trial(Path(tmp) / f"t{k}.bag", "ros1", trial, rig, geom, {"trial_id": f"t{k}"})
            for k in range(DATASET_TRIALS)
        ]
        inputs = [TrialInput(p) for p in paths]
        config = ReplayConfig(segmenter=SEG)

        def raw_all() -> None:
            for p in paths:
                _raw_read(p)

        def replay_one_process(threads: int) -> None:
            replay_batch(inputs, rig, config, threads=threads)

        grid = parse_sweep_grid(["log_tau=-30:-10:16", "w1=1.0,0.9,0.8,0.7,0.6"])
        jobs = usable_cores()
        t = interleaved_best(
            {
                "raw": (raw_all, 1),
                "one": (lambda: _cold_then(replay_batch, inputs, rig, config, jobs), 1),
                "serial": (lambda: _cold_then(replay_one_process, 1), 1),
                "threaded": (lambda: _cold_then(replay_one_process, jobs), 1),
                "swept": (lambda: _cold_then(run_sweep, inputs, rig, grid, config), 1),
            },
            3,
        )
        raw, one, serial, swept = t["raw"], t["one"], t["serial"], t["swept"]
        threaded = t["threaded"]
    captures = len(trial) * DATASET_TRIALS
    return {
        "replay_vs_raw": figure(raw / one, "ratio", ">= 0.8"),
        "replay_jobs": figure(jobs, "processes", "the usable cores (--jobs default)"),
        "replay_jobs_speedup": figure(serial / one, "x", "none set"),
        "replay_captures_per_s": figure(captures / one, "captures/s", "none set"),
        "replay_serial_vs_raw": figure(raw / serial, "ratio", "none set (one process)"),
        "replay_threads_speedup": figure(
            serial / threaded, "x", f"none set (one process: {jobs} threads against 1)"
        ),
        "sweep80_cost_ratio": figure(swept / serial, "ratio", "<= 3"),
    }


def rrd_figures() -> Figures:
    """Writing one 9-camera capture to an .rrd: raw pixels, the default (pixels JPEG-encoded
    by view) and a recording's JPEG bytes passed through.
    Each capture's images differ (shifted and noisy), so the file cannot deduplicate."""
    import cv2

    from mts_eval.model import CameraImage, Step
    from mts_eval.report.rerun_view import JPEG_QUALITY, save_rrd

    step0 = bench_trial(1).steps[0]
    rng = np.random.default_rng(0)
    geom = get_geometry("harvey-2019")
    n = 20
    raw_steps, jpeg_steps = [], []
    for k in range(n):
        raw, jpg = [], []
        for im in step0.images:
            noise = rng.integers(-3, 4, im.rgb.shape)
            rgb = np.clip(np.roll(im.rgb, k, axis=1) + noise, 0, 255).astype(np.uint8)
            _, data = cv2.imencode(".jpg", rgb[..., ::-1].copy())
            raw.append(CameraImage(im.index, rgb, step0.t_ns + k))
            jpg.append(CameraImage(im.index, rgb, step0.t_ns + k, None, data.tobytes(), "jpeg"))
        raw_steps.append(Step(k, step0.t_ns + k, tuple(raw), step0.ee_pose))
        jpeg_steps.append(Step(k, step0.t_ns + k, tuple(jpg), step0.ee_pose))
    out: Figures = {}
    with tempfile.TemporaryDirectory() as tmp:
        kinds: tuple[tuple[str, list[Step], int | None], ...] = (("raw", raw_steps, None),)
        kinds += (("default", raw_steps, JPEG_QUALITY),)
        kinds += (("jpeg", jpeg_steps, JPEG_QUALITY),)  # the recording's JPEG passed through
        for kind, steps, quality in kinds:
            path = Path(tmp) / f"{kind}.rrd"

            def write(
                p: Path = path, s: list = steps, name: str = kind, q: int | None = quality
            ) -> None:
                save_rrd(p, name, s, geom, None, {}, None, q)

            spent = min(_timed(write) for _ in range(2))
            goal = "<= 0.2" if kind == "default" else "none set"
            out[f"rrd_ms_per_capture_{kind}"] = figure(spent / n * 1e3, "ms", "none set")
            out[f"rrd_mb_per_capture_{kind}"] = figure(path.stat().st_size / n / 1e6, "MB", goal)
    return out


def run() -> Figures:
    return {**replay_figures(), **sim_figures(), **rrd_figures()}
