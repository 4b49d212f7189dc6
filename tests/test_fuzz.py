"""A fuzz suite of our own: small recordings of every format, mutated with a seeded RNG
(truncations, byte flips, zeroed blocks, empty and noise files, wrong extensions, broken
ROS 2 metadata), run through info, doctor, replay, report and view --save.

Each run must end without a traceback or a hang, with a documented exit code, leave no
partial output, and — for a format that carries checksums (MCAP) — give the clean run's
numbers whenever it exits 0. ``make test`` runs a seeded subset; ``make fuzz``
(MTS_FUZZ=full) runs every mutant (at least 300) through every command.
"""

import os
import shutil
import signal
import zlib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from mts_eval.cli import main
from mts_eval.geometry import get_geometry
from mts_eval.importers import get_rig
from mts_eval.sim.recorder import write_trial
from tests.trials import authors_fields, make_trial

FULL = os.environ.get("MTS_FUZZ") == "full"
BASES = {  # name -> (format, recording name, file inside a folder recording)
    "ros1": ("ros1", "t.bag", None),
    "mcap": ("mcap", "t.mcap", None),
    "mcap-ros1": ("mcap-ros1", "t.mcap", None),
    "ros2-mcap": ("ros2-mcap", "t", "t.mcap"),
    "ros2-sqlite3": ("ros2-sqlite3", "t", "t.db3"),
    "mat": ("mat", "t.mat", None),
}
CHECKSUMMED = ("mcap", "mcap-ros1", "ros2-mcap")
METRICS = ["trial", "method", "steps", "p_0", "p_N", "delta_area_pct", "f_N", "stop_reason"]
TIMEOUT_S = 60
EXIT_CODES = {"info": {0, 2}, "doctor": {0, 1, 2}, "replay": {0, 2}, "report": {0, 2}}
EXIT_CODES["view"] = {0, 2}


def _mutations(folder: bool) -> list[tuple[str, tuple]]:
    """(name, mutation): a mutation is the arguments of ``_apply``, with positions as
    fractions of the file's length and seeds for the flips (the same list every run)."""
    out: list[tuple[str, tuple]] = []
    for frac in (0.0005, 0.01, 0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 0.8, 0.9, 0.95, 0.99, 0.999):
        out.append((f"truncate-{frac}", ("truncate", frac)))
    out.append(("truncate-last-byte", ("truncate", None)))
    for n in (1, 10, 100):
        for seed in range(10):
            out.append((f"flip{n}-{seed}", ("flip", n, seed)))
    for frac in (0.1, 0.35, 0.6, 0.85):
        out.append((f"zero4k-{frac}", ("zero", frac)))
    out += [("empty", ("empty",)), ("noise", ("noise",))]
    if folder:
        out += [(f"metadata-{m}", ("metadata", m)) for m in METADATA_BREAKS]
    else:
        out += [("wrong-extension", ("rename",))]
    return out


METADATA_BREAKS = ("delete", "truncate", "garbage", "double-counts", "wrong-storage", "no-files")


def _apply(target: Path, data_file: Path, mutation: tuple) -> Path:
    """Mutate the copy ``target`` (a file, or a folder with ``data_file`` inside);
    returns the path to give the commands."""
    kind, *args = mutation
    data = bytearray(data_file.read_bytes())
    if kind == "truncate":
        data_file.write_bytes(
            bytes(data[: len(data) - 1 if args[0] is None else int(len(data) * args[0])])
        )
    elif kind == "flip":
        rng = np.random.default_rng(args[1])
        for pos in rng.integers(0, len(data), args[0]):
            data[pos] ^= 1 << int(rng.integers(8))
        data_file.write_bytes(bytes(data))
    elif kind == "zero":
        at = int(len(data) * args[0])
        data[at : at + 4096] = bytes(len(data[at : at + 4096]))
        data_file.write_bytes(bytes(data))
    elif kind == "empty":
        data_file.write_bytes(b"")
    elif kind == "noise":
        data_file.write_bytes(np.random.default_rng(7).bytes(len(data)))
    elif kind == "rename":
        other = {".bag": ".mcap", ".mcap": ".bag", ".mat": ".bag"}[target.suffix]
        return target.rename(target.with_suffix(other))
    elif kind == "metadata":
        _break_metadata(target / "metadata.yaml", args[0])
    return target


def _break_metadata(meta: Path, how: str) -> None:
    text = meta.read_text()
    if how == "delete":
        meta.unlink()
    elif how == "truncate":
        meta.write_text(text[: len(text) // 2])
    elif how == "garbage":
        meta.write_text("rosbag2_bagfile_information: [unclosed\n")
    elif how == "double-counts":
        meta.write_text(text.replace("message_count: 3", "message_count: 6"))
    elif how == "wrong-storage":
        meta.write_text(text.replace("storage_identifier: ", "storage_identifier: x"))
    elif how == "no-files":
        meta.write_text(text.replace("- t.", "- missing."))


@pytest.fixture(scope="module")
def bases(tmp_path_factory):
    """Each base recording and its clean replay's numbers."""
    root = tmp_path_factory.mktemp("fuzz-bases")
    trial = make_trial(n_steps=3, size=(32, 24), labels=False)
    meta = {"trial_id": "t", "method": "3dmts", "condition": {"theta": 45.0}}
    rig, geom = get_rig("harvey-2019"), get_geometry("harvey-2019")
    out = {}
    for name, (fmt, rec, inner) in BASES.items():
        path = root / name / rec
        path.parent.mkdir()
        if fmt == "mat":
            from scipy.io import savemat

            savemat(path, authors_fields(trial))
        else:
            write_trial(path, fmt, trial, rig, geom, meta)
        res = _cli(["replay", str(path), "--out", str(root / f"{name}-clean")])
        assert res.exit_code == 0, res.output
        clean = pd.read_csv(root / f"{name}-clean" / "trials.csv")[METRICS]
        out[name] = (path, inner, clean)
    return out


class HangError(Exception):
    pass


def _alarm(signum, frame):
    raise HangError


def _cli(args: list[str]):
    """One in-process CLI run, stopped as a hang after TIMEOUT_S."""
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(TIMEOUT_S)
    try:
        return CliRunner().invoke(main, args)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _cases(full: bool) -> list[tuple[str, str, tuple]]:
    cases = [
        (base, name, m) for base in BASES for name, m in _mutations(BASES[base][2] is not None)
    ]
    if full:
        return cases
    rng = np.random.default_rng(0)
    return [cases[i] for i in sorted(rng.choice(len(cases), 48, replace=False))]


CASES = _cases(FULL)


def test_the_full_set_has_at_least_300_mutants():
    assert len(_cases(full=True)) >= 300


def _commands(full: bool, out: Path) -> list[list[str]]:
    commands = [["info"], ["doctor"], ["replay", "--out", str(out / "replay")]]
    if full:
        commands += [
            ["report", "--by", "theta", "--max-trial-plots", "1", "--out", str(out / "report")],
            ["view", "--save", str(out / "rrd")],
        ]
    return commands


@pytest.mark.parametrize("base, name, mutation", CASES, ids=[f"{b}-{n}" for b, n, _ in CASES])
def test_mutant(bases, tmp_path, base, name, mutation):
    clean_path, inner, clean = bases[base]
    target = tmp_path / "in" / clean_path.name
    target.parent.mkdir()
    if clean_path.is_dir():
        shutil.copytree(clean_path, target)
    else:
        shutil.copy(clean_path, target)
    data_file = target / inner if inner else target
    given = _apply(target, data_file, mutation)
    out = tmp_path / "out"
    out.mkdir()
    # report and view on every mutant of the full set, and on every fourth here
    full = FULL or zlib.crc32(f"{base}-{name}".encode()) % 4 == 0
    for command in _commands(full, out):
        args = [command[0], str(given), *command[1:]]
        res = _cli(args)
        assert not isinstance(res.exception, HangError), f"hang: {args}"
        assert res.exit_code in EXIT_CODES[command[0]], (args, res.output)
        assert isinstance(res.exception, SystemExit | type(None)), (args, res.exc_info)
        assert "Traceback" not in res.output, (args, res.output)
        if res.exit_code != 0 and command[0] != "doctor":
            assert "error:" in res.output or "failed:" in res.output, (args, res.output)
        written = sorted(p.name for p in out.iterdir())
        if command[0] in ("replay", "report", "view"):
            name_out = Path(command[-1]).name
            assert (name_out in written) == (res.exit_code == 0), (args, written, res.output)
        assert not [w for w in written if w.startswith(".")], (args, written)  # no temp left
        if command[0] == "replay" and res.exit_code == 0 and base in CHECKSUMMED:
            got = pd.read_csv(out / "replay" / "trials.csv")[METRICS]
            pd.testing.assert_frame_equal(got, clean, obj=f"{base} {name}")
