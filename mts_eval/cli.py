"""The ``mts-eval`` command line: parse, call the library, print. Nothing else lives here."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from collections.abc import Callable, Collection, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from mts_eval import __version__
from mts_eval.errors import MtsError, OutputExistsError, UntrustedPickleError

if TYPE_CHECKING:  # the library is imported where a command uses it: --help stays fast
    from mts_eval.importers import RigProfile, TrialInput
    from mts_eval.importers.labelled import LabelledCount
    from mts_eval.replay import ReplayConfig
    from mts_eval.report.runs import ReplayRun


class _Group(click.Group):
    """A click group that turns MtsError, an OSError (a full disk, say) and usage errors
    into one ``error:`` line and exit code 2, and an interruption (Ctrl-C, SIGTERM) into
    one line and exit code 130."""

    def main(self, *args: Any, standalone_mode: bool = True, **kwargs: Any) -> Any:
        signal.signal(signal.SIGTERM, _interrupt)
        try:
            rv = super().main(*args, standalone_mode=False, **kwargs)  # type: ignore[call-overload]
        except click.exceptions.NoArgsIsHelpError as err:
            click.echo(err.format_message())
            sys.exit(2)
        except click.UsageError as err:
            where = f" (see '{err.ctx.command_path} --help')" if err.ctx else ""
            click.echo(f"error: {err.format_message()}{where}", err=True)
            sys.exit(2)
        except click.ClickException as err:
            click.echo(f"error: {err.format_message()}", err=True)
            sys.exit(err.exit_code)
        except click.Abort:
            click.echo("error: interrupted; no output written", err=True)
            sys.exit(130)
        if standalone_mode:
            sys.exit(rv if isinstance(rv, int) else 0)
        return rv

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except OutputExistsError as err:  # the library says what exists; the flag is the CLI's
            click.echo(f"error: {err}; use --force to replace it", err=True)
            sys.exit(2)
        except UntrustedPickleError as err:
            click.echo(f"error: {err}: {FLAG_HINTS[err.kind]}", err=True)
            sys.exit(2)
        except MtsError as err:
            click.echo(f"error: {err}", err=True)
            sys.exit(2)
        except OSError as err:  # the machine's, not the data's: a full disk, a path in use
            where = f"{err.filename}: " if err.filename else ""
            click.echo(f"error: {where}{err.strerror or err}", err=True)
            sys.exit(2)


def _interrupt(signum: int, frame: Any) -> None:
    """SIGTERM unwinds like Ctrl-C, so that temporary outputs are removed."""
    raise KeyboardInterrupt


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="mts-eval")
def main() -> None:
    """Replay, tune and report 3D Move to See camera-array trials."""


@main.group(cls=_Group)
def geometry() -> None:
    """Camera-array geometries (offsets of each camera from the reference)."""


@geometry.command("list")
def geometry_list() -> None:
    """List the geometry presets and their parameters."""
    from mts_eval.geometry import GEOMETRIES

    for name, (_, defaults, about) in GEOMETRIES.items():
        params = ",".join(f"{k}={v:g}" for k, v in defaults.items())
        click.echo(f"{name + (':' + params if params else ''):28s} {about}")


@geometry.command("show")
@click.argument("spec")
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
def geometry_show(spec: str, as_json: bool) -> None:
    """Show a geometry: SPEC is a preset (``sphere:r=0.06``) or a .toml file."""
    import numpy as np

    from mts_eval.geometry import get_geometry

    d = get_geometry(spec).to_dict()
    if as_json:
        click.echo(json.dumps(d, indent=2))
        return
    click.echo(
        f"{d['name']} {d['params'] or ''}  reference camera {d['reference_index']}, "
        f"image {d['image_size'][0]}x{d['image_size'][1]}, "
        f"FOV {d['fov_deg'][0]:g} x {d['fov_deg'][1]:g} deg"
    )
    click.echo(
        f"{'cam':>3} {'x':>8} {'y':>8} {'z':>8}   {'u_x':>7} {'u_y':>7} {'u_z':>7}  {'|v|':>7}"
    )
    for c in d["cameras"]:
        v, u = np.array(c["offset"]), np.array(c["unit"])
        click.echo(
            f"{c['index']:>3} {v[0]:8.4f} {v[1]:8.4f} {v[2]:8.4f}   "
            f"{u[0]:7.3f} {u[1]:7.3f} {u[2]:7.3f}  {c['norm']:7.4f}"
        )
    click.echo(f"condition number of U: {d['condition_number']:.3f}")


@main.group(cls=_Group)
def segment() -> None:
    """Segmenters: list them, fit the Gaussian, evaluate against ground truth."""


@segment.command("list")
def segment_list() -> None:
    """List the registered segmenters (built-ins and plugins)."""
    from mts_eval.segment import segmenter_names

    for name in segmenter_names():
        click.echo(name)


def _jobs_option(ranged: bool = True) -> Any:
    """``--jobs``: worker processes, by default the usable cores (or $MTS_EVAL_JOBS); at
    least 1 (``ranged``), or checked by the caller."""

    def cores() -> int:
        from mts_eval.parallel import usable_cores

        return usable_cores()

    return click.option(
        "--jobs",
        type=click.IntRange(min=1) if ranged else int,
        default=cores,
        envvar="MTS_EVAL_JOBS",
        show_default="the usable cores, or $MTS_EVAL_JOBS",
        help="Worker processes.",
    )


def _stack(fn: Any, opts: list[Any]) -> Any:
    """Apply click decorators so that they show in list order."""
    for opt in reversed(opts):
        fn = opt(fn)
    return fn


def _pairs(
    dataset: tuple[str, ...], images: str | None, masks: str | None, rig_name: str | None
) -> tuple[Iterator[tuple[Any, Any]], LabelledCount | None]:
    """Labelled images from trials (DATASET..., each read with ``rig_name`` or else its
    manifest's rig, with what was read counted as they are) or from image/mask folders
    (no count: every image has its mask)."""
    from mts_eval.importers import expand_inputs, get_rig, refuse_same_content
    from mts_eval.importers.labelled import LabelledCount, labelled_images
    from mts_eval.segment.folders import image_mask_pairs

    if dataset:
        rig = get_rig(rig_name) if rig_name else None
        count, inputs = LabelledCount(), expand_inputs(list(dataset))
        refuse_same_content(inputs)
        return labelled_images(inputs, rig, count), count
    if not (images and masks):
        raise MtsError("give a DATASET (trials with ground truth) or --images and --masks")
    return image_mask_pairs(Path(images), Path(masks)), None


def _said_labelled(count: LabelledCount | None) -> list[dict[str, str]]:
    """Say what the labelled images were (how many, of how many trials, and the camera
    images left out for want of a label), list the trials that failed, and return them."""
    from mts_eval.replay.batch import failure

    if count is None:
        return []
    click.echo(f"{count.images} labelled image(s) of {count.trials} trial(s)")
    for what, n in count.assumed.items():
        click.echo(f"warning: {n} trial(s): assumed {what}", err=True)
    if count.unlabelled:
        click.echo(
            f"warning: {count.unlabelled} camera image(s) without a label image left out",
            err=True,
        )
    failed = [failure(path, "read", err) for path, err in count.failed]
    _print_failures(failed)
    return failed


def _labelled_options(fn: Any) -> Any:
    opts = [
        click.argument("dataset", nargs=-1),
        click.option(
            "--images",
            type=click.Path(exists=True, file_okay=False),
            help="Folder of images: PNG, JPEG, BMP or TIFF (instead of a DATASET).",
        ),
        click.option(
            "--masks",
            type=click.Path(exists=True, file_okay=False),
            help="Masks named as the images (PNG, BMP or TIFF); non-zero = target.",
        ),
        click.option(
            "--rig",
            "rig_name",
            default=None,
            help="Rig profile (name or .toml) [each dataset's manifest's, else harvey-2019].",
        ),
        click.option("--force", is_flag=True, help="Overwrite existing outputs."),
    ]
    return _stack(fn, opts)


@segment.command("fit")
@_labelled_options
@click.option("--out", required=True, type=click.Path(dir_okay=False))
def segment_fit(
    dataset: tuple[str, ...],
    images: str | None,
    masks: str | None,
    rig_name: str | None,
    force: bool,
    out: str,
) -> None:
    """Estimate mu and sigma^2 of the rotated-HSV Gaussian from labelled pixels."""
    import numpy as np

    from mts_eval.model import LABEL_TARGET
    from mts_eval.segment import fit

    labelled, count = _pairs(dataset, images, masks, rig_name)
    pairs = list(labelled)
    model = fit([rgb for rgb, _ in pairs], [lab == LABEL_TARGET for _, lab in pairs])
    failed = _said_labelled(count)
    model.save(Path(out), force)
    click.echo(
        f"fitted on {model.n_pixels} pixels of {len(pairs)} images: "
        f"mu = {np.round(model.mu, 2).tolist()}, var = {np.round(model.var, 2).tolist()}"
    )
    click.echo(f"wrote {out}")
    _exit_if_failed(failed, "listed above")


@segment.command("eval")
@_labelled_options
@click.option("--segmenter", "spec", default="rotated-hsv-gaussian", show_default=True)
@click.option(
    "--tau-grid",
    default="-40:-5:36",
    show_default=True,
    help="log-tau grid START:STOP:COUNT (inclusive), or comma-separated values.",
)
@click.option("--out", required=True, type=click.Path(file_okay=False))
def segment_eval(
    dataset: tuple[str, ...],
    images: str | None,
    masks: str | None,
    rig_name: str | None,
    force: bool,
    spec: str,
    tau_grid: str,
    out: str,
) -> None:
    """IoU, precision, recall and p error per tau against ground truth; table and PR PNG."""
    from mts_eval.fileio import atomic_write_text
    from mts_eval.registry import parse_grid
    from mts_eval.report.plots import precision_recall_plot
    from mts_eval.report.runs import write_failures
    from mts_eval.segment import get_segmenter, threshold_once
    from mts_eval.segment.evaluate import evaluate_tau_grid
    from mts_eval.segment.gaussian import RotatedHsvGaussian

    seg = get_segmenter(spec)
    if not isinstance(seg, RotatedHsvGaussian):
        raise MtsError(f"segment eval sweeps tau of rotated-hsv-gaussian, not {seg.name!r}")
    threshold_once([spec], True)
    labelled, count = _pairs(dataset, images, masks, rig_name)
    table = evaluate_tau_grid(seg, parse_grid(tau_grid), labelled)
    failed = _said_labelled(count)
    out_dir = Path(out)
    atomic_write_text(out_dir / "segment_eval.csv", table.to_csv(index=False), force)
    precision_recall_plot(table, out_dir / "precision_recall.png", spec, force)
    write_failures(out_dir, failed, force)
    click.echo(table.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    click.echo(f"wrote {out_dir / 'segment_eval.csv'} and {out_dir / 'precision_recall.png'}")
    _exit_if_failed(failed)


@main.group(cls=_Group)
def estimator() -> None:
    """Single-view estimators of the gradient direction: list them, fit mask-moments."""


@estimator.command("list")
def estimator_list() -> None:
    """List the registered estimators (built-ins and plugins)."""
    from mts_eval.estimators import estimator_names

    for name in estimator_names():
        click.echo(name)


@estimator.command("fit")
@click.argument("export_dir", type=click.Path(file_okay=False))
@click.option(
    "--segmenter",
    "seg_spec",
    default="rotated-hsv-gaussian",
    show_default=True,
    help="The segmenter whose mask the features come from (used again when estimating).",
)
@click.option("--out", required=True, type=click.Path(dir_okay=False), help="model.toml")
@click.option("--force", is_flag=True, help="Replace an existing --out.")
def estimator_fit(export_dir: str, seg_spec: str, out: str, force: bool) -> None:
    """Fit mask-moments on an export folder's train split (mts-eval export).

    Least squares of the unit gradient direction and the centring's pitch and roll on
    the reference mask's moments (centroid offset, sqrt p, p). Use the model as
    --estimator mask-moments:model=OUT.
    """
    from mts_eval.estimators.moments import fit

    if Path(out).exists() and not force:
        raise MtsError(f"{out} exists; use --force to replace it")
    model = fit(Path(export_dir), seg_spec)
    model.save(Path(out), force)
    stats = model.fit
    for split in ("train", "val", "test"):
        if f"n_{split}" in stats:
            click.echo(
                f"{split}: {stats[f'n_{split}']} examples, median angle to the array's "
                f"direction {stats[f'median_angle_{split}_deg']:.2f} deg"
            )
    unknown = stats["n_train"] - stats["n_train_pitch_roll"]
    if unknown:
        click.echo(
            f"pitch and roll fitted on {stats['n_train_pitch_roll']} of them ({unknown} "
            "without: no target in the reference image)"
        )
    click.echo(f"wrote {out}")


@main.group(cls=_Group)
def rig() -> None:
    """Rig profiles: where a recording keeps cameras, pose, joints and logged values."""


@rig.command("list")
def rig_list() -> None:
    """List the built-in rig profiles."""
    from mts_eval.importers import get_rig, rig_names

    for name in rig_names():
        click.echo(f"{name:16s} {get_rig(name).about}")


@rig.command("show")
@click.argument("name")
@click.option("--json", "as_json", is_flag=True)
def rig_show(name: str, as_json: bool) -> None:
    """Show a rig profile (a built-in name or a .toml file) as TOML that --rig reads."""
    from mts_eval.importers import get_rig
    from mts_eval.layout.rig import rig_toml

    profile = get_rig(name)
    click.echo(
        json.dumps(profile.to_dict(), indent=2) if as_json else rig_toml(profile), nl=as_json
    )


@rig.command("init")
@click.argument("name")
def rig_init(name: str) -> None:
    """Print a commented profile template: mts-eval rig init my-rig > my-rig.toml"""
    from mts_eval.layout.rig import rig_template

    click.echo(rig_template(name), nl=False)


@contextmanager
def _progress(label: str) -> Iterator[Callable[[int, int], None]]:
    """Progress of a batch on stderr: a bar on a terminal; elsewhere (make, CI, a log) one
    line at each tenth of the tasks."""
    if sys.stderr.isatty():
        with click.progressbar(length=1, label=label, file=sys.stderr) as bar:

            def advance(done: int, total: int) -> None:
                bar.length = total
                bar.update(1)

            yield advance
        return
    shown: set[int] = set()

    def line(done: int, total: int) -> None:
        tenth = done * 10 // max(total, 1)
        if tenth not in shown:
            shown.add(tenth)
            click.echo(f"{label}: {done}/{total}", err=True)

    yield line


def _fmt_rate(rate: float | None) -> str:
    return f"{rate:8.2f} Hz" if rate is not None else "       - Hz"


@main.command()
@click.argument("recordings", nargs=-1, required=True)
@click.option("--json", "as_json", is_flag=True)
def info(recordings: tuple[str, ...], as_json: bool) -> None:
    """Container, storage, compression, duration; per topic its type, count and rate."""
    from mts_eval.importers.inspect import disagreement_text, recording_info

    results, failed = [], []
    for path in recordings:
        try:
            results.append(recording_info(path))
            if results[-1]["count_disagreements"]:
                d = results[-1]["count_disagreements"]
                said = [(x["topic"], x["said"], x["counted"]) for x in d]
                click.echo(f"warning: {path}: {disagreement_text(said)}", err=True)
        except MtsError as err:
            failed.append(str(err))
            click.echo(f"error: {err}", err=True)
    if as_json:
        click.echo(json.dumps(results, indent=2))
    else:
        for d in results:
            click.echo(
                f"{d['path']}: {d['container']}, {d['storage']}, compression "
                f"{d['compression']}, {d['messages']} messages, {d['duration_s']:.3f} s"
            )
            for t in d["topics"]:
                click.echo(
                    f"  {t['topic']:40s} {t['type']:40s} {t['count']:7d} {_fmt_rate(t['rate_hz'])}"
                )
    if failed:
        sys.exit(2)


@main.command()
@click.argument("recordings", nargs=-1, required=True)
@click.option(
    "--rig",
    "rig_name",
    default=None,
    help="Rig profile (name or .toml) [each dataset's manifest's, else harvey-2019].",
)
@click.option("--json", "as_json", is_flag=True)
def doctor(recordings: tuple[str, ...], rig_name: str | None, as_json: bool) -> None:
    """Check that each recording (or each one a dataset or manifest lists) can be replayed
    as a trial of its rig; exit 1 if not."""
    from mts_eval.importers import expand_inputs, get_rig, input_rig
    from mts_eval.importers.inspect import checks_json
    from mts_eval.importers.inspect import doctor as run_doctor

    chosen = get_rig(rig_name) if rig_name else None
    inputs = expand_inputs(list(recordings))
    report, bad = {}, 0
    for inp in inputs:
        profile = input_rig(inp, chosen)
        checks = run_doctor(str(inp.path), profile)
        report[str(inp.path)] = checks_json(checks)
        bad += any(c.status == "FAIL" for c in checks)
        if not as_json:
            click.echo(f"{inp.path} (rig {profile.name}):")
            for c in checks:
                click.echo(f"  {c.line()}")
    if as_json:
        click.echo(json.dumps(report, indent=2))
    if bad:
        click.echo(f"{bad} of {len(inputs)} recording(s) cannot be replayed", err=True)
        sys.exit(1)


@main.command()
@click.argument("out", type=click.Path(file_okay=False))
@click.option(
    "--grid",
    default="table2",
    show_default=True,
    help="A built-in grid (table2, real, random, authors-vrep, spheres: "
    "mts_eval/sim/grids.toml) or a grid .toml file.",
)
@click.option("--trials", type=int, default=None, help="Scenes to simulate (default: the grid's).")
@click.option(
    "--format",
    "fmt",
    default="ros1",
    show_default=True,
    type=click.Choice(["ros1", "ros2-mcap", "ros2-sqlite3", "mcap"]),
)
@click.option("--seed", type=int, default=0, show_default=True)
@_jobs_option()
@click.option(
    "--segmenter",
    "seg_spec",
    default="ground-truth",
    show_default=True,
    help="What the simulated controllers segment with.",
)
@click.option("--compressed", is_flag=True, help="JPEG image_raw/compressed topics.")
@click.option(
    "--method",
    "methods",
    multiple=True,
    type=click.Choice(["3dmts", "naive", "single-view"]),
    help="Run only these methods (default 3dmts and naive, on the same scenes); "
    "single-view needs --estimator.",
)
@click.option(
    "--estimator",
    default=None,
    metavar="SPEC",
    help="The single-view estimator that steers --method single-view, e.g. "
    "mask-moments:model=model.toml (mts-eval estimator fit) or onnx:model=net.onnx.",
)
@click.option(
    "--geometry",
    "geom_spec",
    default=None,
    help="The array the controllers use instead of the grid's, e.g. a camera subset "
    "(harvey-2019:cameras=plus); every camera is still recorded.",
)
@click.option(
    "--resume",
    is_flag=True,
    help="Finish an interrupted simulation of OUT (same options): recordings that read "
    "back whole are kept.",
)
def simulate(
    out: str,
    grid: str,
    trials: int | None,
    fmt: str,
    seed: int,
    jobs: int,
    seg_spec: str,
    compressed: bool,
    methods: tuple[str, ...],
    estimator: str | None,
    geom_spec: str | None,
    resume: bool,
) -> None:
    """Run 3DMTS and the naive baseline (and a single-view estimator) closed-loop; record
    trials like the real rig."""
    import pandas as pd

    from mts_eval.fileio import atomic_write_text
    from mts_eval.sim.run import load_grid, simulate_dataset

    out_dir = Path(out)
    load_grid(grid)  # a bad grid is one line before anything starts
    try:
        with _progress("simulating") as progress:
            rows, kept = simulate_dataset(
                out_dir,
                grid,
                trials,
                fmt,
                seed,
                jobs,
                seg_spec,
                compressed,
                methods or ("3dmts", "naive"),
                progress,
                resume,
                geom_spec,
                estimator,
                _warn_line,
            )
    except KeyboardInterrupt:
        done = len(list((out_dir / "recordings").glob("t*")))
        click.echo(
            f"error: interrupted; {done} finished recording(s) kept in {out_dir}: run the same "
            "command with --resume to finish it",
            err=True,
        )
        sys.exit(130)
    if kept:
        click.echo(f"resumed: {kept} of {len(rows)} recordings were finished and unchanged")
    table = pd.DataFrame(rows)
    atomic_write_text(out_dir / "summary.csv", table.to_csv(index=False))
    from mts_eval.report.stats import METHOD_MEANS, method_means

    means = pd.DataFrame(method_means(table)).T[list(METHOD_MEANS)].rename_axis("method")
    click.echo(f"{len(rows)} trials in {out_dir}/recordings, manifest {out_dir / 'manifest.toml'}")
    click.echo(
        f"means of the closed-loop runs, p as the controllers measured it ({seg_spec}; "
        "replay and report recompute them with the segmenter they are given):"
    )
    click.echo(means.to_string(float_format=lambda v: f"{v:.3f}"))


@main.command()
@click.argument("out", type=click.Path(file_okay=False))
@click.option(
    "--scenes",
    type=int,
    default=25,
    show_default=True,
    help="Scenes per option, each run at both noise levels and by both methods.",
)
@click.option("--option", "options", multiple=True, help="Only these options (repeatable).")
@click.option("--seed", type=int, default=0, show_default=True)
@_jobs_option()
@click.option("--force", is_flag=True, help="Replace an existing OUT.")
def calibrate(
    out: str, scenes: int, options: tuple[str, ...], seed: int, jobs: int, force: bool
) -> None:
    """Which modelling choice explains the gap to the paper: the authors-vrep grid under
    each option (calibration.md/.csv, runs.csv, run.json)."""
    from mts_eval.report.runs import write_calibration

    params = {"scenes": scenes, "options": list(options), "seed": seed}
    with _progress("calibrating") as progress:
        table = write_calibration(
            Path(out),
            scenes,
            seed,
            jobs,
            list(options),
            params,
            force,
            progress,
            _warn_line,
        )
    click.echo(table)
    click.echo(f"wrote {out}/calibration.md, calibration.csv, runs.csv, run.json")


def _replay_options(fn: Any) -> Any:
    """The settings replay recomputes with (shared by replay and report)."""
    opts = [
        click.option(
            "--rig",
            "rig_name",
            default=None,
            help="Rig profile: a name or .toml file [each manifest's rig, else harvey-2019].",
        ),
        click.option(
            "--segmenter",
            "seg_spec",
            default="rotated-hsv-gaussian",
            show_default=True,
            help="A segmenter spec (mts-eval segment list), or 'logged': the p "
            "values the controller logged.",
        ),
        click.option(
            "--geometry",
            "geom_spec",
            default=None,
            help="Array geometry (default: the trial's recorded one, else the rig's).",
        ),
        click.option(
            "--gradient",
            type=click.Choice(["paper", "relative"]),
            default=None,
            help="Gradient form [recorded, else relative].",
        ),
        click.option(
            "--w1", type=float, default=None, help="Weight of p [1 - w2, else recorded, else 1]."
        ),
        click.option(
            "--w2", type=float, default=None, help="Weight of m [1 - w1, else recorded, else 0]."
        ),
        click.option(
            "--eps",
            type=float,
            default=None,
            help="Stop when the mean |grad f| falls to this [recorded, else 1.5].",
        ),
        click.option(
            "--p-max",
            "p_max",
            type=float,
            default=None,
            help="Stop at this p_ref [recorded, else 0.4].",
        ),
        click.option(
            "--k-max",
            "k_max",
            type=int,
            default=None,
            help="Stop after this many steps [recorded, else 125].",
        ),
        click.option(
            "--queue-init",
            type=float,
            default=None,
            help="Authors' stopping-queue start value, 0 = the paper's window [recorded, else 50].",
        ),
        click.option(
            "--moving-average",
            is_flag=True,
            help="Feed the gradient and the stop the authors' ROS filter of p (mean of each "
            "camera's last 5 readings, from zeros); p_0, p_N, dA and f_N stay the images'.",
        ),
        _jobs_option(ranged=False),  # checked with the other settings
        click.option(
            "--threads",
            type=int,
            default=None,
            envvar="MTS_EVAL_THREADS",
            show_default="the usable cores over the worker processes busy, or $MTS_EVAL_THREADS",
            help="Threads segmenting each capture's images at once, in each worker process "
            "(rotated-hsv-gaussian; the same p on any number).",
        ),
        click.option(
            "--dask",
            default=None,
            metavar="ADDRESS",
            help="Run the per-trial tasks on Dask distributed: a scheduler address, "
            "or 'local' for a local cluster of --jobs workers.",
        ),
        click.option("--trust-pickle", is_flag=True, help="Allow .pickle trial files."),
        click.option(
            "--strict",
            is_flag=True,
            help="Fail a trial whose recording had a capture dropped (a camera missing).",
        ),
        click.option("--force", is_flag=True, help="Replace an existing --out."),
    ]
    return _stack(fn, opts)


def _warn_line(line: str) -> None:
    """One warning line on stderr (a library call's ``said``)."""
    click.echo(f"warning: {line}", err=True)


def _warn(lines: list[str]) -> list[str]:
    """Print each line as a warning on stderr; returns them (for run.json)."""
    for w in lines:
        _warn_line(w)
    return lines


def _reading_args(kw: dict[str, Any]) -> tuple[str, ...]:
    """The options given that change how the recordings are read, as command-line
    arguments (for a replay command that reproduces a result)."""
    rig = ("--rig", kw["rig_name"]) if kw.get("rig_name") else ()
    flags = [("--strict", "strict"), ("--trust-pickle", "trust_pickle")]
    return (*rig, *(flag for flag, name in flags if kw.get(name)))


def _rig(kw: dict[str, Any]) -> RigProfile | None:
    """The --rig profile, or None: each trial then takes its manifest's rig."""
    from mts_eval.importers import get_rig

    return get_rig(kw["rig_name"]) if kw["rig_name"] else None


def _config(kw: dict[str, Any]) -> ReplayConfig:
    from mts_eval.geometry import in_folder
    from mts_eval.registry import with_full_paths
    from mts_eval.replay import ReplayConfig

    # files by their full paths, as run.json keeps them: a later report reads the same
    geometry, estimator = kw["geom_spec"], kw.get("estimator")
    return ReplayConfig(
        segmenter=with_full_paths(kw["seg_spec"], Path.cwd()),
        geometry=None if geometry is None else in_folder(geometry, Path.cwd()),
        gradient=kw["gradient"],
        w1=kw["w1"],
        w2=kw["w2"],
        eps=kw["eps"],
        p_max=kw["p_max"],
        k_max=kw["k_max"],
        queue_init=kw["queue_init"],
        moving_average=bool(kw.get("moving_average")),
        estimator=None if estimator is None else with_full_paths(estimator, Path.cwd()),
    )


def _estimator_option(fn: Any) -> Any:
    """--estimator: a single-view estimator scored against the array at every step."""
    return click.option(
        "--estimator",
        default=None,
        metavar="SPEC",
        help="Also score a single-view estimator at every step (mts-eval estimator list), "
        "e.g. mask-moments:model=model.toml or onnx:model=net.onnx: its direction's angle "
        "to the whole array's gradient and to the true one (est_* columns).",
    )(fn)


def _check_settings(
    config: ReplayConfig, kw: dict[str, Any], inputs: tuple[str, ...]
) -> tuple[list[TrialInput], list[str]]:
    """The trials to read, and the warnings said about them (for run.json); fails once,
    before any trial is read, on settings that would fail every trial (and on an --out
    that would replace an input)."""
    from mts_eval.fileio import refuse_overlap
    from mts_eval.geometry import get_geometry
    from mts_eval.importers import expand_inputs, get_rig, refuse_same_content
    from mts_eval.replay import LOGGED, rig_robot
    from mts_eval.segment import get_segmenter

    trial_inputs = expand_inputs(list(inputs), kw["trust_pickle"])
    if not trial_inputs:
        raise MtsError("no trials given")
    refuse_same_content(trial_inputs)
    if kw["jobs"] < 1:
        raise MtsError(f"--jobs must be at least 1, got {kw['jobs']}")
    out = kw.get("out")
    if out:
        refuse_overlap(Path(out), [Path(i) for i in inputs] + [i.path for i in trial_inputs])
        if Path(out).exists() and not kw["force"]:
            raise MtsError(f"{out} exists; use --force to replace it")
    seg = None if config.segmenter == LOGGED else get_segmenter(config.segmenter)
    _check_threads(kw["threads"], seg)
    if config.geometry:  # a subset alone ("cameras=plus") is checked on a 3 x 3 array
        get_geometry(config.geometry, get_geometry("harvey-2019"))
    if config.estimator:
        from mts_eval.estimators import get_estimator

        get_estimator(config.estimator)
    names = [kw["rig_name"]] if kw["rig_name"] else sorted({i.rig for i in trial_inputs if i.rig})
    for name in names:  # every rig named, and its robot, loads once before any trial
        rig_robot(get_rig(name))
    return _with_chosen_rig(trial_inputs, kw["rig_name"])


def _default_threads(kw: dict[str, Any], tasks: int) -> None:
    """--threads, unless given: the usable cores over the processes the run keeps busy."""
    from mts_eval.parallel import worker_threads

    if kw["threads"] is None:
        kw["threads"] = worker_threads(kw["jobs"], tasks, kw["dask"])


def _check_threads(threads: int | None, seg: Any) -> None:
    """--threads: from 1 to numba's most; a warning where more than one cannot be used
    (``seg`` None: p as logged)."""
    from mts_eval.segment.base import SupportsMany
    from mts_eval.segment.threads import max_threads, parallel_layer

    if threads is None:
        return
    if not 1 <= threads <= max_threads():
        raise MtsError(f"--threads must be from 1 to {max_threads()} (the cores), got {threads}")
    if threads == 1:
        return
    why = parallel_layer()
    if seg is None:
        why = "p is read from the log"
    elif why is None and not isinstance(seg, SupportsMany):
        why = f"segmenter {seg.name} segments one image at a time"
    if why:
        click.echo(f"warning: --threads {threads}: each capture on one thread: {why}", err=True)


def _with_chosen_rig(
    trial_inputs: list[TrialInput], rig_name: str | None
) -> tuple[list[TrialInput], list[str]]:
    """With --rig every trial is read with that rig (run.json's trial inputs name the rig
    used), and one warning per manifest rig it replaces says so."""
    from collections import Counter
    from dataclasses import replace

    from mts_eval.importers import get_rig

    if not rig_name:
        return trial_inputs, []
    chosen = get_rig(rig_name).name
    named = Counter(get_rig(i.rig).name for i in trial_inputs if i.rig)
    said = _warn(
        [
            f"--rig {rig_name} replaces rig {rig}, which the manifest names for {n} trial(s)"
            for rig, n in named.items()
            if rig != chosen
        ]
    )
    used = str(Path(rig_name).resolve()) if rig_name.endswith(".toml") else rig_name
    return [replace(i, rig=used) for i in trial_inputs], said


def _run_replay(inputs: tuple[str, ...], kw: dict[str, Any]) -> ReplayRun:
    """Replay the inputs; each failed trial is one line on stderr."""
    import pandas as pd

    from mts_eval.replay import replay_batch
    from mts_eval.replay.config import setting_files
    from mts_eval.report.runs import ReplayRun, replay_warnings

    config = _config(kw)
    trial_inputs, said = _check_settings(config, kw, inputs)
    _default_threads(kw, len(trial_inputs))
    files = setting_files(config, [i.rig for i in trial_inputs])  # as they are replayed
    with _progress("replaying") as progress:
        result = replay_batch(
            trial_inputs,
            _rig(kw),
            config,
            kw["jobs"],
            kw["dask"],
            kw["strict"],
            progress,
            kw["threads"],
        )
    _print_failures(result.failed)
    steps, trials = pd.DataFrame(result.steps), pd.DataFrame(result.trials)
    paths = [i.path for i in trial_inputs]
    warnings = said + _warn(replay_warnings(trials, steps) + result.notes)
    return ReplayRun(config, trial_inputs, steps, trials, result.failed, paths, warnings, files)


def _replayed(inputs: tuple[str, ...], kw: dict[str, Any]) -> ReplayRun:
    """A replay folder read back, or the inputs replayed now. Replay settings given with a
    replay folder change nothing (it is reported as it was replayed): one warning says so."""
    from mts_eval.fileio import refuse_overlap
    from mts_eval.report.runs import is_replay_dir, load_replay_dir

    folders = [i for i in inputs if is_replay_dir(Path(i))]
    if folders and len(inputs) > 1:
        raise click.UsageError(
            f"{folders[0]} is a replay folder, which is read alone: give it as the only input "
            "(or give the recordings, to replay them together now)"
        )
    if folders:
        if kw.get("out"):
            refuse_overlap(Path(kw["out"]), [Path(inputs[0])])
        ctx = click.get_current_context()
        ignored = [
            p.opts[0]
            for p in ctx.command.params
            if p.name in REPLAY_SETTINGS
            and ctx.get_parameter_source(str(p.name)) == click.core.ParameterSource.COMMANDLINE
        ]
        line = (
            f"{inputs[0]} is a replay folder, reported as it was replayed: "
            f"{', '.join(ignored)} ignored (replay the recordings to apply them)"
        )
        said = _warn([line]) if ignored else []
        run = load_replay_dir(Path(inputs[0]), kw["trust_pickle"], _warn_line)
        run.warnings[:0] = said  # and run.json with them
        return run
    return _run_replay(inputs, kw)


# the parameters of _replay_options that change what a replay computes
REPLAY_SETTINGS: tuple[str, ...] = ("seg_spec", "geom_spec", "gradient", "w1", "w2", "eps")
REPLAY_SETTINGS += ("p_max", "k_max", "queue_init", "strict", "moving_average")
SWEPT_AS = {"seg_spec": "segmenter", "geom_spec": "geometry"}  # option -> grid name


def _given_once(swept: Collection[str], what: str) -> None:
    """Refuse a setting given both as an option and in the grid (``what``): the grid's
    values replaced the option's, unsaid."""
    ctx = click.get_current_context()
    given = (click.core.ParameterSource.COMMANDLINE, click.core.ParameterSource.ENVIRONMENT)
    for p in ctx.command.params:
        name = SWEPT_AS.get(str(p.name), str(p.name))
        if (
            p.name in REPLAY_SETTINGS
            and name in swept
            and ctx.get_parameter_source(str(p.name)) in given
        ):
            raise click.UsageError(f"{name} is set by {p.opts[0]} and by {what}: give it once")


# What the command line adds to a library error of these kinds: the flag that answers it.
FLAG_HINTS = {"untrusted-pickle": "pass --trust-pickle if you trust this file"}


def _print_failures(failed: list[dict[str, str]]) -> None:
    for f in failed:
        hint = FLAG_HINTS.get(f.get("kind", ""))
        click.echo(f"failed: {f['error']}" + (f": {hint}" if hint else ""), err=True)


def _exit_if_failed(failed: list[dict[str, str]], listed: str = "listed in failures.csv") -> None:
    """Exit 1 when some trials failed (the others were written, with failures.csv)."""
    if failed:
        click.echo(f"{len(failed)} trial(s) failed ({listed})", err=True)
        sys.exit(1)


@main.command()
@click.argument("inputs", nargs=-1, required=True)
@_replay_options
@_estimator_option
@click.option("--out", required=True, type=click.Path(file_okay=False))
def replay(inputs: tuple[str, ...], out: str, **kw: Any) -> None:
    """Recompute p, m, f, gradients and stopping for recorded trials (or manifests).

    \b
    Examples:
      mts-eval replay datasets/demo --segmenter logged --out replays/demo
      mts-eval replay trial.bag --segmenter rotated-hsv-gaussian:log_tau=-20 \\
          --w1 0.8 --w2 0.2 --eps 1.5 --out replays/t
      mts-eval replay datasets/demo --geometry cameras=plus --out replays/plus
    """
    from mts_eval.report.runs import summary_text, write_replay_dir

    run = _run_replay(inputs, {**kw, "out": out})
    if run.trials.empty:
        raise MtsError(f"no trial could be replayed ({len(run.failed)} failed); nothing written")
    write_replay_dir(Path(out), run, kw["force"])
    click.echo(summary_text(run.trials))
    failures = ", failures.csv" if run.failed else ""
    click.echo(f"wrote {out}/steps.parquet, trials.csv, run.json{failures}")
    _exit_if_failed(run.failed)


@main.command()
@click.argument("inputs", nargs=-1, required=True)
@click.option(
    "--by",
    "by",
    required=True,
    help="The condition that makes the rows: theta, w, r, sigma (the paper's), or any "
    "condition key the trials record (a manifest's condition table, e.g. a leaf density).",
)
@_replay_options
@_estimator_option
@click.option("--out", required=True, type=click.Path(file_okay=False))
@click.option("--rerun", "with_rerun", is_flag=True, help="Also one .rrd per trial (rrd/).")
@click.option(
    "--raw-images", is_flag=True, help="Raw colour images in the .rrd files (default: JPEG)."
)
@click.option(
    "--max-trial-plots",
    type=click.IntRange(min=0),
    default=40,
    show_default=True,
    help="Per-trial trajectory plots to draw (the first N trials).",
)
def report(
    inputs: tuple[str, ...],
    by: str,
    out: str,
    with_rerun: bool,
    raw_images: bool,
    max_trial_plots: int,
    **kw: Any,
) -> None:
    """The paper-style table (mean f_N and delta-A per method, by condition), plots.

    \b
    Examples:
      mts-eval report replays/demo --by theta --out reports/demo-theta
      mts-eval report datasets/demo --by sigma --segmenter logged --rerun --out reports/s
    """
    from mts_eval.report.runs import summary_text, write_report

    run = _replayed(inputs, {**kw, "out": out})
    printed, warned = len(run.failed), len(run.warnings)
    md = write_report(
        Path(out), run, _rig(kw), by, kw["force"], with_rerun, max_trial_plots, raw_images,
        kw["jobs"],
    )  # fmt: skip
    _print_failures(run.failed[printed:])  # those of the .rrd files
    _warn(run.warnings[warned:])  # and a worker's death while plotting or writing .rrd
    click.echo(md)
    click.echo(summary_text(run.trials))
    click.echo(
        f"wrote {out}/: table.md/.csv/.tex/.html, trials.csv, run.json, plots (PNG)"
        + (", rrd/<trial>.rrd" if with_rerun else "")
        + (", failures.csv" if run.failed else "")
    )
    _exit_if_failed(run.failed)


def _holdout_options(fn: Any) -> Any:
    """--holdout and --holdout-seed (sweep, tune)."""
    fn = click.option(
        "--holdout-seed", type=int, default=0, show_default=True, help="Draws the held-out scenes."
    )(fn)
    return click.option(
        "--holdout",
        type=float,
        default=None,
        help="Hold out this share of the scenes (e.g. 0.3): the best setting is chosen on "
        "the others and measured on these, so its figure is not the best of many noisy ones.",
    )(fn)


@main.command()
@click.argument("inputs", nargs=-1, required=True)
@click.option(
    "--grid",
    "grid_items",
    multiple=True,
    required=True,
    help="NAME=VALUES (repeatable): comma-separated values or START:STOP:COUNT (COUNT "
    "values from START to STOP inclusive), e.g. 'log_tau=-30:-10:21' or 'w1=0.8,1.0'. "
    "Names: tau, log_tau, w1, w2, eps, p_max, k_max, gradient, geometry, segmenter. The "
    "default log tau of rotated-hsv-gaussian is about -17.1 (Mahalanobis distance 3).",
)
@click.option(
    "--best-by",
    "--metric",
    "best_by",
    type=click.Choice(["delta_area_pct", "f_N", "angle_to_true_deg"]),
    default="delta_area_pct",
    show_default=True,
    help="What ranks the settings: mean 3DMTS dA or f_N (higher is better), or the median "
    "angle to the true gradient (lower is better; recordings that carry it).",
)
@_holdout_options
@_replay_options
@click.option("--out", required=True, type=click.Path(file_okay=False))
def sweep(
    inputs: tuple[str, ...],
    grid_items: tuple[str, ...],
    best_by: str,
    holdout: float | None,
    holdout_seed: int,
    out: str,
    **kw: Any,
) -> None:
    """Metrics for every combination of the grid's parameters, and the best setting.

    \b
    Examples:
      mts-eval sweep datasets/demo --grid 'log_tau=-30:-10:21' --grid 'w1=1,0.8' \\
          --out sweeps/tau-w1
      mts-eval sweep datasets/demo --segmenter logged --grid 'cameras=all,plus,corners' \\
          --metric angle_to_true_deg --out sweeps/cameras
    """
    from mts_eval.sweep import parse_sweep_grid, run_sweep

    grid = parse_sweep_grid(list(grid_items))
    _given_once(grid.values, "--grid")
    trial_inputs, said = _check_settings(_config(kw), {**kw, "out": out}, inputs)
    _default_threads(kw, len(trial_inputs))
    notes: list[str] = []  # tasks run again after a worker died
    with _progress("sweeping") as progress:
        rows, failed = run_sweep(
            trial_inputs, _rig(kw), grid, _config(kw), kw["jobs"], kw["dask"], progress,
            notes.append, kw["threads"],
        )  # fmt: skip
    _print_failures(failed)
    if rows.empty:
        raise MtsError(f"no trial could be swept ({len(failed)} failed); nothing written")
    params: dict[str, Any] = {"grid": list(grid_items), "best_by": best_by}
    if holdout is not None:
        from mts_eval.sweep import held_out

        params |= {"holdout": holdout, "holdout_seed": holdout_seed}
        rows = rows.assign(held_out=held_out(rows, holdout, holdout_seed).to_numpy())
    _rank_and_write(
        rows, grid, best_by, inputs, trial_inputs, failed, params, out, kw, said=said, notes=notes
    )


@main.command()
@click.argument("inputs", nargs=-1, required=True)
@click.option(
    "--space",
    "space_items",
    multiple=True,
    required=True,
    help="NAME=LOW:HIGH (a range) or NAME=A,B,... (choices), repeatable, e.g. "
    "'log_tau=-30:-10', 'w1=0.5:1', 'eps=0.5:3', 'gradient=paper,relative', "
    "'cameras=all,plus'. Names as for sweep --grid; k_max ranges are whole numbers.",
)
@click.option(
    "--n-trials",
    type=click.IntRange(min=1),
    default=50,
    show_default=True,
    help="Optuna trials the study holds when done (a study continued counts its earlier ones).",
)
@click.option(
    "--metric",
    "best_by",
    type=click.Choice(["delta_area_pct", "f_N", "angle_to_true_deg"]),
    default="delta_area_pct",
    show_default=True,
    help="The objective, as sweep --metric ranks it.",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the TPE sampler.")
@click.option(
    "--tau-levels",
    type=int,
    default=201,
    show_default=True,
    help="Thresholds a log tau range is segmented on, evenly spaced (at most 255).",
)
@click.option(
    "--study",
    "study_path",
    default=None,
    type=click.Path(dir_okay=False),
    help="SQLite file of the Optuna study [OUT.study.db beside --out]. Finished trials are "
    "kept there as they finish; the same command run again continues the study.",
)
@_holdout_options
@_replay_options
@click.option("--out", required=True, type=click.Path(file_okay=False))
def tune(
    inputs: tuple[str, ...],
    space_items: tuple[str, ...],
    n_trials: int,
    best_by: str,
    seed: int,
    tau_levels: int,
    study_path: str | None,
    holdout: float | None,
    holdout_seed: int,
    out: str,
    **kw: Any,
) -> None:
    """Search the settings with Optuna (TPE) where a sweep grid would be too large.

    Each trial is read and segmented once; each Optuna trial scores one setting on all of
    them. The settings tried are ranked as sweep ranks a grid, and the best is printed as
    the replay command that reproduces it. The second example continues the study of the
    first (kept in tunes/tau-w1.study.db) to 60 trials. Needs the tune extra: pip install
    'mts-eval[tune]'.

    \b
    Examples:
      mts-eval tune datasets/demo --space 'log_tau=-30:-10' --space 'w1=0.5:1' \\
          --n-trials 40 --out tunes/tau-w1
      mts-eval tune datasets/demo --space 'log_tau=-30:-10' --space 'w1=0.5:1' \\
          --n-trials 60 --out tunes/tau-w1 --force
    """
    import pandas as pd

    from mts_eval.tune import (
        held_out_rows,
        optimise,
        parse_space,
        prepare,
        require_optuna,
        setup_doc,
        split,
        study_table,
    )
    from mts_eval.tune import sweep_grid as grid_of

    require_optuna()  # the extra is installed, before any trial is read
    space = parse_space(list(space_items), tau_levels)
    _given_once(space.names(), "--space")
    trial_inputs, said = _check_settings(_config(kw), {**kw, "out": out}, inputs)  # refuses --out
    _default_threads(kw, len(trial_inputs))
    notes: list[str] = []  # tasks run again after a worker died
    with _progress("reading") as progress:
        tuning, failed = prepare(
            trial_inputs,
            _rig(kw),
            space,
            _config(kw),
            best_by,
            kw["strict"],
            kw["jobs"],
            kw["dask"],
            progress,
            notes.append,
            kw["threads"],
        )
    _print_failures(failed)
    if not tuning.data:
        raise MtsError(f"no trial could be read ({len(failed)} failed); nothing written")
    db = Path(study_path or f"{Path(out)}.study.db")
    split_by = None if holdout is None else (holdout, holdout_seed)
    tuning, held = (tuning, None) if split_by is None else split(tuning, *split_by)
    setup = setup_doc(trial_inputs, list(space_items), tau_levels, tuning, split_by, _rig(kw))
    with _progress("tuning") as progress:
        study, rows = optimise(tuning, db, setup, n_trials, seed, progress)
    if rows.empty:
        raise MtsError(f"{db}: no Optuna trial scored a setting; nothing written")
    if held is not None:  # the held-out scenes at every setting tried, never optimised on
        rows = pd.concat([rows.assign(held_out=False), held_out_rows(study, held)])
    params = {"space": list(space_items), "best_by": best_by, "n_trials": n_trials}
    params |= {"seed": seed, "tau_levels": tau_levels}
    if split_by is not None:
        params |= {"holdout": holdout, "holdout_seed": holdout_seed}
    extra = {"study": str(db.resolve()), "optuna_trials": len(study.trials)}
    table = study_table(study)
    _rank_and_write(
        rows, grid_of(space), best_by, inputs, trial_inputs, failed, params, out, kw, table, extra,
        said, notes,
    )  # fmt: skip


def _held_out_line(
    rows: Any, held: Any, best: Any, grid: Any, by: str, extra: dict[str, Any]
) -> str:
    """The best setting on the held-out scenes (recorded in ``extra``), or why its figure
    is optimistic without them."""
    from mts_eval.sweep import held_out_result

    if held is None:
        return (
            "chosen and measured on the same trials, its figure is biased up (the best of "
            "many noisy ones); measure it on scenes it was not chosen on (--holdout 0.3)"
        )
    row, text = held_out_result(rows, held, best, grid, by)
    extra["held_out"] = None if row is None else row.to_dict()
    return text


def _rank_and_write(
    rows: Any,
    grid: Any,
    best_by: str,
    inputs: tuple[str, ...],
    trial_inputs: list[TrialInput],
    failed: list[dict[str, str]],
    params: dict[str, Any],
    out: str,
    kw: dict[str, Any],
    study: Any = None,
    extra: dict[str, Any] | None = None,
    said: list[str] | None = None,
    notes: list[str] | None = None,
) -> None:
    """Rank the settings of a sweep (or a tune's ``study``), print the best with the
    command that reproduces it, and write the output folder (``said``: warnings printed
    before the trials were read; ``notes``: warnings of the batch, a worker's death)."""
    from mts_eval.replay import config_dict
    from mts_eval.replay.config import setting_files
    from mts_eval.report.runs import replay_warnings, write_sweep
    from mts_eval.sweep import best_text, inert_text, rank, replay_command

    r = rank(rows, grid, best_by, full_grid=study is None)
    best = r.best
    command = (
        None
        if best is None
        else replay_command(best, r.keys, list(inputs), _config(kw), _reading_args(kw))
    )
    params = {**params, **config_dict(_config(kw))}
    warnings = [*(said or []), *_warn(replay_warnings(rows) + list(notes or []))]
    if r.inert:
        warnings += _warn([inert_text(r.inert, best_by)])
    specs = [str(v) for k in ("segmenter", "geometry") for v in grid.values.get(k, [])]
    files = setting_files(_config(kw), [i.rig for i in trial_inputs], specs)
    extra = {"inert": r.inert, "replay_command": command, "files": files, **(extra or {})}
    lines = (
        []
        if best is None
        else [best_text(best, best_by, r.keys, r.summary), f"reproduce it: {command}"]
    )
    if best is not None:
        lines.append(_held_out_line(rows, rows.get("held_out"), best, grid, best_by, extra))
    if r.fixed:  # a NaN in every setting is no setting (log_tau of a segmenter without one)
        first = r.summary.iloc[0]
        same = ", ".join(f"{k}={first[k]!s}" for k in r.fixed if first[k] == first[k])
        lines += [f"in every setting: {same}"] if same else []
    page = (best_by, r.swept, lines, r.shown)
    write_sweep(
        Path(out),
        rows,
        r.summary,
        params,
        trial_inputs,
        failed,
        best,
        kw["force"],
        warnings,
        extra,
        page,
        study,
    )
    click.echo(r.shown.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    for line in lines:
        click.echo(line)
    kind = "sweep" if study is None else "tune"
    click.echo(
        f"wrote {out}/{kind}.csv, {kind}_trials.csv, {kind}.html, {kind}.png, run.json"
        + (", study.csv" if study is not None else "")
        + (", failures.csv" if failed else "")
    )
    _exit_if_failed(failed)


@main.command()
@click.argument("inputs", nargs=-1, required=True)
@_replay_options
@click.option("--out", required=True, type=click.Path(file_okay=False))
@click.option(
    "--format",
    "formats",
    type=click.Choice(["parquet", "mat"]),
    multiple=True,
    help="Parquet (Hugging Face datasets, Image feature) and/or the authors' .mat layout [both].",
)
@click.option(
    "--split",
    default="0.7,0.15,0.15",
    show_default=True,
    help="Fractions of the scenes for train, val and test (no scene in two splits).",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Seeds the scene split.")
def export(
    inputs: tuple[str, ...], out: str, formats: tuple[str, ...], split: str, seed: int, **kw: Any
) -> None:
    """Training data for single-view estimators: one example per step (the reference
    image, the array's gradient direction, |grad f|, the centring corrections, the true
    gradient where recorded, every camera's p, pose, trial, condition), split by scene."""
    from mts_eval.report.runs import write_export

    try:
        fractions = tuple(float(f) for f in split.split(","))
    except ValueError:
        raise MtsError(f"--split {split!r}: three numbers, e.g. 0.7,0.15,0.15") from None
    run = _replayed(inputs, {**kw, "out": out})
    formats = formats or ("parquet", "mat")
    table = write_export(Path(out), run, _rig(kw), fractions, seed, formats, kw["force"])  # type: ignore[arg-type]
    counts = table.groupby("split").size().to_dict()
    click.echo(f"{len(table)} examples: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    files = {"parquet": "data/<split>.parquet", "mat": "MTSdataset.mat"}
    names = ", ".join(files[f] for f in formats)
    click.echo(f"wrote {out}/: README.md (dataset card), run.json, {names}")
    _exit_if_failed(run.failed)


@main.command()
@click.argument("inputs", nargs=-1, required=True)
@click.option("--trial", "trial_id", default=None, help="Only this trial.")
@click.option(
    "--save",
    "save",
    type=click.Path(),
    default=None,
    help="Write .rrd: a file for one trial, else a folder of <trial>.rrd.",
)
@click.option("--spawn", is_flag=True, help="Open a Rerun viewer (needs a display).")
@click.option(
    "--bind",
    default="127.0.0.1",
    show_default=True,
    help="Address --serve listens on (0.0.0.0: every interface).",
)
@click.option("--port", type=int, default=9090, show_default=True, help="Web viewer port.")
@click.option(
    "--raw-images", is_flag=True, help="Raw colour images (default: JPEG, about 18x smaller)."
)
@click.option(
    "--serve",
    is_flag=True,
    help="Serve the recordings to a web viewer (rerun --serve-web; Ctrl-C stops).",
)
@_replay_options
def view(
    inputs: tuple[str, ...],
    trial_id: str | None,
    save: str | None,
    spawn: bool,
    raw_images: bool,
    serve: bool,
    bind: str,
    port: int,
    **kw: Any,
) -> None:
    """Inspect trials in Rerun: INPUTS are recordings, manifests, datasets, a replay folder,
    or .rrd files written before (--spawn, --serve)."""
    from mts_eval.report.runs import save_rrds

    if not (save or spawn or serve):
        raise MtsError("say where: --save OUT.rrd (or a folder), --spawn or --serve")
    if all(i.endswith(".rrd") for i in inputs):  # recordings written before: open them
        if save:
            raise MtsError("the inputs are .rrd files already: --spawn or --serve them")
        _open_viewer([Path(i) for i in inputs], spawn, serve, bind, port, None)
        return
    run = _replayed(inputs, {**kw, "out": save})
    target = Path(save) if save else None
    printed, warned = len(run.failed), len(run.warnings)
    files, failed = save_rrds(run, _rig(kw), target, trial_id, kw["force"], raw_images, kw["jobs"])
    _print_failures(failed[printed:])  # those of the .rrd files
    _warn(run.warnings[warned:])
    if target is not None:
        for f in files:
            click.echo(f"wrote {f}")
    _open_viewer(files, spawn, serve, bind, port, None if target else files[0].parent)
    _exit_if_failed(failed)


def _open_viewer(
    files: list[Path], spawn: bool, serve: bool, bind: str, port: int, temporary: Path | None
) -> None:
    """Show ``files`` in a Rerun viewer (``spawn``) or serve them to a web viewer on
    ``bind``:``port`` (``serve``, until Ctrl-C); a ``temporary`` folder of them is removed
    when the viewer is done with it."""
    import shutil

    viewer = Path(sys.executable).with_name("rerun")
    command = [str(viewer if viewer.exists() else "rerun"), *map(str, files)]
    try:
        if spawn:
            proc = subprocess.Popen(command)
            if temporary is not None and not serve:
                proc.wait()  # the files must outlive the viewer that reads them
        if serve:
            click.echo(f"serving on http://{bind}:{port} (Ctrl-C stops)", err=True)
            web = ["--serve-web", "--bind", bind, "--web-viewer-port", str(port)]
            subprocess.call([command[0], *web, *command[1:]])
    finally:
        if temporary is not None:
            shutil.rmtree(temporary, ignore_errors=True)
