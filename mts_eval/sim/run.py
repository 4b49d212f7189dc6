"""Simulated experiments: grid -> trial specs -> closed-loop runs -> recordings + manifest.

Trial j of a grid gets its own seed (base seed + j), so the same seed gives the same
scenes, runs and bytes. Both methods run on the same scene (a paired comparison).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import shutil
import tomllib
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from mts_eval import __version__
from mts_eval.errors import MtsError
from mts_eval.estimators import get_estimator
from mts_eval.fileio import atomic_write_text, code_digest, digest, spec_files
from mts_eval.geometry import ArrayGeometry, definition, geometry_file, get_geometry, in_folder
from mts_eval.kinematics import HOME_Q, default_robot
from mts_eval.layout.manifest import MANIFEST, write_manifest
from mts_eval.layout.rig import get_rig
from mts_eval.method import delta_area_pct
from mts_eval.model import Trial
from mts_eval.parallel import Said, parallel_map
from mts_eval.registry import with_full_paths
from mts_eval.schema import check_keys, matches, type_name
from mts_eval.segment import get_segmenter
from mts_eval.sim.controllers import (
    STEP_NS,
    ControllerParams,
    SimRig,
    final_objective,
    measured_p_ref,
    run_3dmts,
    run_naive,
    run_single_view,
)
from mts_eval.sim.recorder import write_trial
from mts_eval.sim.scene import make_scene

GRIDS = "sim/grids.toml"  # the built-in grids, package data
T0_NS = 1_546_300_800_000_000_000  # 2019-01-01, the rig's year
EXT = {"ros1": ".bag", "ros2-mcap": "", "ros2-sqlite3": "", "mcap": ".mcap", "mcap-ros1": ".mcap"}


@dataclass(frozen=True)
class TrialSpec:
    """One simulated condition: scene parameters, array, weights, noise, seed."""

    index: int
    target_yz: tuple[float, float]
    occluder_yz: tuple[float, float] | None
    theta: float
    w1: float
    w2: float
    r: float
    sigma: float
    seed: int
    geometry: str
    alpha: float = 0.001
    eps: float = 1.5
    p_max: float = 0.4
    loop: dict[str, Any] = field(default_factory=dict)  # other ControllerParams of the grid

    def condition(self) -> dict[str, Any]:
        return {
            "scene": self.index,
            "theta": self.theta,
            "w1": self.w1,
            "w2": self.w2,
            "w": f"[{self.w1:g},{self.w2:g}]",
            "r": self.r,
            "sigma": self.sigma,
            "target_y": self.target_yz[0],
            "target_z": self.target_yz[1],
            "occluder_y": None if self.occluder_yz is None else self.occluder_yz[0],
            "occluder_z": None if self.occluder_yz is None else self.occluder_yz[1],
        }


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise MtsError(f"grid file {path}: {type(err).__name__}: {err}") from None


def load_grid(name_or_path: str) -> dict[str, Any]:
    """A built-in grid by name (``mts_eval/sim/grids.toml``), or a TOML file holding one
    grid; checked
    (see ``check_grid``)."""
    p = Path(name_or_path)
    if p.suffix == ".toml":
        if not p.exists():
            raise MtsError(f"grid file {p}: no such file")
        grid, where = _read_toml(p), f"grid file {p}"
    else:
        grids = tomllib.loads((resources.files("mts_eval") / GRIDS).read_text())
        if name_or_path not in grids:
            raise MtsError(f"unknown grid {name_or_path!r}; known: {', '.join(grids)}")
        grid, where = grids[name_or_path], f"grid {name_or_path!r}"
    check_grid(where, grid)
    return grid


# every key a grid may hold, with its type (lists: the values cycled or combined)
GRID_KEYS: dict[str, Any] = {"about": str, "geometry": str, "theta": list, "w": list}
GRID_KEYS |= {"r": list, "sigma": list, "target_y": list, "target_z": list, "target_yz": list}
GRID_KEYS |= {"occluder_y": list, "occluder_z": list, "occluder_relative": bool}
GRID_KEYS |= {"occluder_orbit": bool}
GRID_KEYS |= {"alpha": float, "eps": float, "p_max": float, "trials": int, "jitter": float}
GRID_KEYS |= {"random": bool, "factorial": bool, "k_max": int, "queue_init": float}
GRID_KEYS |= {"centring": str, "naive_move": str, "noise": str, "final_move": bool}
GRID_KEYS |= {"truth_h": float, "truth_h_fine": float, "gradient": str}
GRID_REQUIRED = ("geometry", "theta", "w", "r", "sigma", "occluder_y", "occluder_z")


# grid lists of numbers, and of pairs of numbers
NUMBER_LISTS = ("theta", "r", "sigma", "target_y", "target_z", "occluder_y", "occluder_z")
PAIR_LISTS = ("w", "target_yz")


def check_grid(where: str, grid: dict[str, Any]) -> None:
    """Known keys of the right types, the required ones present, no empty list, and every
    number finite (TOML reads nan and inf: a theta of nan ran trials that never moved)."""
    check_keys(where, grid, GRID_KEYS)
    for key, value in grid.items():
        if not matches(value, GRID_KEYS[key]):
            raise MtsError(f"{where}: {key!r} must be {type_name(GRID_KEYS[key])}, got {value!r}")
        if isinstance(value, list) and not value:
            raise MtsError(f"{where}: {key!r} is empty")
        if not all(_finite(v) for v in _numbers(where, key, value)):
            raise MtsError(f"{where}: {key!r} must hold finite numbers, got {value!r}")
    targets = ("target_yz",) if "target_yz" in grid else ("target_y", "target_z")
    for key in (*GRID_REQUIRED, *targets):
        if key not in grid:
            raise MtsError(f"{where}: {key!r} is missing")
    if grid.get("random"):
        _check_random(where, grid)


RANDOM_RANGES = ("theta", "target_y", "target_z", "occluder_y", "occluder_z")


def _check_random(where: str, grid: dict[str, Any]) -> None:
    """A random grid draws each of RANDOM_RANGES uniformly from its [low, high]."""
    if grid.get("factorial"):
        raise MtsError(f"{where}: a grid is random or factorial, not both")
    for key in RANDOM_RANGES:
        v = grid.get(key)
        if not (isinstance(v, list) and len(v) == 2 and v[0] <= v[1]):
            raise MtsError(
                f"{where}: a random grid draws {key} from [low, high]: give two numbers, "
                f"low first, got {v!r}"
            )


def _numbers(where: str, key: str, value: Any) -> list[Any]:
    """The numbers a grid value holds: a number list's items, both of each pair of a pair
    list, a float key's value; none of any other key."""
    if key in PAIR_LISTS:
        if not all(isinstance(v, list) and len(v) == 2 for v in value):
            raise MtsError(f"{where}: {key!r} must be a list of pairs, got {value!r}")
        return [x for pair in value for x in pair]
    if key in NUMBER_LISTS:
        return list(value)
    return [value] if GRID_KEYS[key] is float else []


def _finite(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


LOOP_KEYS: tuple[str, ...] = ("k_max", "queue_init", "centring", "naive_move", "noise")
LOOP_KEYS += ("final_move",)
LOOP_KEYS += ("truth_h", "truth_h_fine", "gradient")


def _positions(grid: dict[str, Any]) -> list[tuple[float, float, float, float]]:
    """(target y, target z, occluder y, occluder z) offsets from the nominal target point.
    ``target_yz`` lists target points (else the product of target_y and target_z);
    ``occluder_relative`` places the occluder relative to the target, not the nominal."""
    targets = grid.get("target_yz") or list(itertools.product(grid["target_y"], grid["target_z"]))
    rel = bool(grid.get("occluder_relative"))
    return [
        (ty, tz, oy + (ty if rel else 0.0), oz + (tz if rel else 0.0))
        for (ty, tz), oy, oz in itertools.product(targets, grid["occluder_y"], grid["occluder_z"])
    ]


def orbit(
    target_yz: tuple[float, float], occluder_yz: tuple[float, float], theta_deg: float
) -> tuple[float, float]:
    """The occluder's (y, z) turned by ``theta_deg`` about the target's viewing axis, in
    the sense in which theta turns the leaf in its plane (``model.leaf_frame``: from -y
    toward +z), so that leaf and offset turn as one: a leaf over the target's upper half
    at 0 covers its +y half at 90 and its lower half at 180."""
    t = math.radians(theta_deg)
    dy, dz = occluder_yz[0] - target_yz[0], occluder_yz[1] - target_yz[1]
    return (
        target_yz[0] + dy * math.cos(t) + dz * math.sin(t),
        target_yz[1] - dy * math.sin(t) + dz * math.cos(t),
    )


def grid_specs(grid: dict[str, Any], n_trials: int | None, seed: int) -> list[TrialSpec]:
    """The trial specs of a grid. Conditions are cycled and positions drawn without
    replacement; a ``factorial`` grid instead runs every (condition, position) once (a
    seeded subset of them when fewer trials are asked for)."""
    n = int(n_trials if n_trials is not None else grid.get("trials", 10))
    if n < 1:
        raise MtsError(f"the number of trials must be at least 1, got {n}")
    rng = np.random.default_rng(seed)
    conds = list(itertools.product(grid["theta"], grid["w"], grid["r"], grid["sigma"]))
    positions = _positions(grid)
    order = rng.permutation(len(positions))
    loop = {k: grid[k] for k in LOOP_KEYS if k in grid}
    combos = None
    if grid.get("factorial"):
        combos = list(itertools.product(conds, positions))
        keep = np.sort(rng.permutation(len(combos))[: min(n, len(combos))])
        combos = [combos[i] for i in keep]
        n = len(combos)
    specs = []
    for j in range(n):
        theta, (w1, w2), r, sigma = combos[j][0] if combos else conds[j % len(conds)]
        if combos:
            ty, tz, oy, oz = combos[j][1]
        elif grid.get("random"):
            ty, tz, oy, oz = (rng.uniform(*grid[k]) for k in RANDOM_RANGES[1:])
            theta = float(rng.uniform(*grid["theta"]))
            if grid.get("occluder_relative"):
                oy, oz = oy + ty, oz + tz
        else:
            ty, tz, oy, oz = positions[order[j % len(positions)]]
        if grid.get("occluder_orbit"):
            oy, oz = orbit((ty, tz), (oy, oz), theta)
        if jit := grid.get("jitter", 0.0):
            ty, tz, oy, oz = (v + rng.uniform(-jit, jit) for v in (ty, tz, oy, oz))
        specs.append(
            TrialSpec(
                j,
                (float(ty), float(tz)),
                (float(oy), float(oz)),
                float(theta),
                float(w1),
                float(w2),
                float(r),
                float(sigma),
                seed + j,
                grid["geometry"].format(r=r),
                grid.get("alpha", 0.001),
                grid.get("eps", 1.5),
                grid.get("p_max", 0.4),
                loop,
            )
        )
    return specs


def simulate_trial(
    spec: TrialSpec,
    method: str,
    segmenter: str = "ground-truth",
    base: ControllerParams | None = None,
) -> tuple[Trial, dict[str, Any]]:
    """Run one method on one spec; returns the Trial and its metadata (with a summary)."""
    params = replace(
        base or ControllerParams(),
        w1=spec.w1,
        w2=spec.w2,
        alpha=spec.alpha,
        sigma=spec.sigma,
        eps=spec.eps,
        p_max=spec.p_max,
        **spec.loop,
    )
    geometry = get_geometry(spec.geometry)
    robot = default_robot()
    scene = make_scene(spec.target_yz, spec.occluder_yz, spec.theta, seed=spec.seed)
    rig = SimRig(scene, geometry, robot, get_segmenter(segmenter), seed=spec.seed)
    pose, t0 = robot.frame_pose(HOME_Q), T0_NS + spec.index * 1000 * STEP_NS
    if method == "single-view":
        if params.estimator is None:
            raise MtsError("the single-view method needs an estimator")
        single = get_estimator(params.estimator)
        steps, reason = run_single_view(rig, pose, HOME_Q.copy(), t0, params, single)
    else:
        run = run_3dmts if method == "3dmts" else run_naive
        steps, reason = run(rig, pose, HOME_Q.copy(), t0, params)
    trial_id = sim_trial_id(spec, method)
    p0, pn = (measured_p_ref(s, geometry.ref_index) for s in (steps[0], steps[-1]))
    summary = {
        "trial": trial_id,
        "method": method,
        "steps": len(steps) - 1,
        "p_0": p0,
        "p_N": pn,
        "delta_area_pct": delta_area_pct(p0, pn),
        "f_N": final_objective(steps, params, geometry.ref_index),
        "stop_reason": reason,
        **spec.condition(),
    }
    meta = {
        "trial_id": trial_id,
        "method": method,
        "condition": spec.condition(),
        "scene": scene,
        "seed": spec.seed,
        "geometry": spec.geometry,
        **_recorded_file(spec.geometry, geometry),
        "segmenter": segmenter,
        "params": asdict(params),
        "stop_reason": reason,
        "simulator": f"mts-eval {__version__}",
        "simulator_code": code_digest(),  # the version does not change with the code
        "summary": summary,
    }
    trial = Trial(trial_id, method, tuple(steps), spec.condition(), "simulated", "harvey-2019")  # type: ignore[arg-type]
    return trial, meta


def _recorded_file(spec: str, geometry: ArrayGeometry) -> dict[str, Any]:
    """A geometry file's fields (of ``geometry``, the array ``spec`` names), kept in the
    trial's metadata (``geometry_definition``): the recording then names its array
    whatever becomes of the file."""
    if geometry_file(spec) is None:
        return {}
    return {"geometry_definition": definition(geometry.full())}


def _job(args: tuple[TrialSpec, str, str, Path, str, bool, str | None]) -> dict[str, Any]:
    """Simulate one trial and record it: written under a temporary name, its summary and
    digest noted in ``PROGRESS``, then renamed into place (so a recording that exists is
    whole, and a resumed run keeps it only while its bytes are the ones written)."""
    spec, method, segmenter, out, fmt, compressed, estimator = args
    base = ControllerParams(estimator=estimator) if method == "single-view" else None
    trial, meta = simulate_trial(spec, method, segmenter, base)
    path = out / "recordings" / f"{trial.trial_id}{EXT[fmt]}"
    tmp = path.with_name(f".{path.name}{PARTIAL}")
    row = {**meta["summary"], "recording": str(path.relative_to(out))}
    try:
        geometry = get_geometry(spec.geometry)
        write_trial(tmp, fmt, trial, get_rig("harvey-2019"), geometry, meta, compressed)
        note = json.dumps({"sha256": digest(tmp)[1], "row": row})
        atomic_write_text(out / PROGRESS / f"{path.name}.json", note, force=True)
        os.rename(tmp, path)  # last: a recording in place has its note
    finally:
        _remove(tmp)
    return row


def sim_trial_id(spec: TrialSpec, method: str) -> str:
    """The simulator's name of scene ``spec`` run by ``method``."""
    return f"t{spec.index:04d}-{method}"


def _died(task: tuple[Any, ...], why: str) -> dict[str, str]:
    """``_job``'s result for a trial whose process died (``parallel_map``'s ``died``)."""
    return {"died": f"{sim_trial_id(task[0], task[1])}: {why}"}


PARTIAL = ".partial"
SETTINGS = "simulation.json"  # the options of the run, so that --resume continues it
PROGRESS = ".progress"  # per finished recording: its summary row and digest


def _remove(path: Path) -> None:
    shutil.rmtree(path) if path.is_dir() else path.unlink(missing_ok=True)


def _finished(out: Path, task: tuple[Any, ...]) -> dict[str, Any] | None:
    """The summary row of a task's recording when it was finished and its bytes are the
    ones written, else None (a recording without that proof is removed, to be simulated
    again)."""
    spec, method, _, _, fmt, _, _ = task
    path = out / "recordings" / f"{sim_trial_id(spec, method)}{EXT[fmt]}"
    note = out / PROGRESS / f"{path.name}.json"
    try:
        done = json.loads(note.read_text())
        if path.exists() and digest(path)[1] == done["sha256"]:
            return dict(done["row"])
    except (OSError, ValueError, KeyError, TypeError):
        pass
    _remove(path)
    note.unlink(missing_ok=True)
    return None


def _start(out: Path, settings: dict[str, Any], resume: bool) -> None:
    """A new OUT (absent or empty), or with ``resume`` one begun with the same settings."""
    saved = out / SETTINGS
    if not resume:
        if out.exists() and any(out.iterdir()):
            hint = " (an interrupted simulation: resuming it finishes it)" if saved.exists() else ""
            raise MtsError(f"{out} exists and is not empty{hint}; choose a new folder")
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(saved, json.dumps(settings, indent=2) + "\n")
        return
    if (out / MANIFEST).exists():
        raise MtsError(f"{out / MANIFEST} exists: that simulation finished; nothing to resume")
    if not saved.exists():
        raise MtsError(f"{out}: no {SETTINGS}, so nothing to resume")
    before = json.loads(saved.read_text())
    if before.get("code") != settings["code"]:
        raise MtsError(
            f"resuming: mts-eval's code has changed since {out} was begun (its {SETTINGS} "
            "holds another code digest): the recordings would mix two simulators; simulate "
            "into a new folder"
        )
    for name, sha in settings.get("files", {}).items():
        if before.get("files", {}).get(name) != sha:
            raise MtsError(
                f"resuming: {name} has changed since {out} was begun (its {SETTINGS} holds "
                "another SHA-256): the recordings would mix two set-ups; resume with the "
                "files the simulation began with"
            )
    for key in settings:
        if before.get(key) != settings[key]:
            raise MtsError(
                f"resuming: {key} was {before.get(key)!r} in {saved}, now {settings[key]!r}; "
                "resume with the settings the simulation began with"
            )
    for stale in (out / "recordings").glob(f".*{PARTIAL}"):
        _remove(stale)  # left by a run that was killed


def _with_array(specs: list[TrialSpec], spec: str) -> list[TrialSpec]:
    """``specs`` run with the array ``spec`` instead of the grid's, each with the condition
    r of that array: its radius where it has one (sphere), the grid's where it is the
    grid's own array (a camera subset of it), else its largest camera offset (before, the
    grid's r was kept: a custom array recorded as r = 0.048, harvey-2019's). The recording
    layout holds harvey-2019's nine cameras, so an array of another count is refused."""
    g = get_geometry(spec)
    n = get_rig("harvey-2019").n_cameras
    if g.n_cameras != n:
        raise MtsError(
            f"geometry {spec!r} has {g.n_cameras} cameras; the simulator records the "
            f"harvey-2019 layout of {n}"
        )
    grids = {s.geometry for s in specs}  # the grid's arrays, each compared once
    own = {k: np.array_equal(g.offsets, get_geometry(k).offsets) for k in grids}
    radius = round(float(np.linalg.norm(g.offsets, axis=1).max()), 4)
    return [
        replace(
            s,
            geometry=spec,
            r=float(g.params["r"]) if "r" in g.params else s.r if own[s.geometry] else radius,
        )
        for s in specs
    ]


def simulate_dataset(
    out: Path,
    grid_name: str,
    n_trials: int | None,
    fmt: str,
    seed: int,
    jobs: int = 1,
    segmenter: str = "ground-truth",
    compressed: bool = False,
    methods: tuple[str, ...] = ("3dmts", "naive"),
    progress: Callable[[int, int], None] | None = None,
    resume: bool = False,
    geometry: str | None = None,
    estimator: str | None = None,
    said: Said | None = None,
) -> tuple[list[dict[str, Any]], int]:
    """Simulate a grid into ``out``: recordings/, manifest.toml (written last: a folder
    without it is unfinished) and simulation.json. With ``resume``, recordings that read
    back whole are kept. Returns the summary rows and how many recordings were kept.
    ``said``: ``parallel_map``'s (scenes run again after a worker died)."""
    if fmt not in EXT:
        raise MtsError(f"unknown format {fmt!r}; known: {', '.join(EXT)}")
    grid = load_grid(grid_name)
    specs = grid_specs(grid, n_trials, seed)
    if estimator is not None:  # its model file by its full path, as for the geometry
        estimator = with_full_paths(estimator, Path.cwd())
    if geometry is not None:  # the controllers' array instead of the grid's (e.g. a subset)
        geometry = in_folder(geometry, Path.cwd())  # a file: found wherever the workers run
        specs = _with_array(specs, geometry)
    settings: dict[str, Any] = {"grid": grid_name, "trials": n_trials, "format": fmt}
    settings |= {"seed": seed}
    settings |= {"geometry": geometry, "estimator": estimator}
    if ("single-view" in methods) != (estimator is not None):
        raise MtsError("an estimator goes with the single-view method (and it needs one)")
    if estimator is not None:
        get_estimator(estimator)  # a bad spec is one line before anything starts
    get_segmenter(segmenter)  # and so is a bad segmenter, before OUT is begun
    settings |= {"segmenter": segmenter, "compressed": compressed, "methods": list(methods)}
    named = (settings[k] for k in ("grid", "geometry", "segmenter", "estimator"))
    settings |= {"code": code_digest(), "files": spec_files(named)}
    _start(out, settings, resume)
    (out / "recordings").mkdir(parents=True, exist_ok=True)
    tasks = [(s, m, segmenter, out, fmt, compressed, estimator) for s in specs for m in methods]
    done = {n: row for n, t in enumerate(tasks) if (row := _finished(out, t)) is not None}
    todo = [t for n, t in enumerate(tasks) if n not in done]
    made = parallel_map(_job, todo, jobs, progress=progress, died=_died, said=said)
    lost = [r["died"] for r in made if "died" in r]
    if lost:
        raise MtsError(
            f"{len(lost)} simulation(s) lost their process ({'; '.join(lost)}); the "
            f"{len(made) - len(lost) + len(done)} finished are kept in {out}: run the same "
            "command with --resume"
        )
    fresh = iter(made)
    rows = [done[n] if n in done else next(fresh) for n in range(len(tasks))]
    write_manifest(
        out / MANIFEST,
        {"name": out.name, "rig": "harvey-2019", "grid": grid_name, "seed": seed, "format": fmt},
        [
            {
                "recording": r["recording"],
                "trial_id": r["trial"],
                "method": r["method"],
                "condition": {k: v for k, v in task[0].condition().items() if v is not None},
            }
            for task, r in zip(tasks, rows, strict=True)
        ],
    )
    shutil.rmtree(out / PROGRESS, ignore_errors=True)  # the manifest now says it is finished
    return rows, len(done)
