"""What the user already has is safe: outputs never replace inputs, concurrent runs never
mix, interruptions leave nothing half-written, and bad settings fail in one line first."""

import hashlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from mts_eval.cli import main
from mts_eval.errors import MtsError
from mts_eval.fileio import digest
from mts_eval.importers import get_rig
from mts_eval.layout.manifest import read_manifest
from mts_eval.report.outputs import write_dir


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.fixture
def dataset(sim_dataset):
    return sim_dataset


@pytest.mark.parametrize(
    "given, out",
    [(".", "."), (".", "recordings"), (".", ".."), ("recordings/t0000-3dmts.bag", "recordings")],
)
def test_an_output_over_an_input_is_refused(dataset, given, out):
    """--out that is, lies inside or contains an input: refused even with --force, and
    nothing is touched."""
    before = sorted(p.name for p in (dataset / "recordings").iterdir())
    res = run("replay", dataset / given, "--segmenter", "logged", "--out", dataset / out, "--force")
    assert res.exit_code == 2 and "choose an output folder outside the inputs" in res.output
    assert len(res.output.strip().splitlines()) == 1, res.output
    assert sorted(p.name for p in (dataset / "recordings").iterdir()) == before


def test_an_os_error_is_one_line(dataset, tmp_path):
    """An --out under a file (or a full disk: the OSError of a worker) was a traceback."""
    (tmp_path / "f").write_text("")
    res = run("replay", dataset, "--segmenter", "logged", "--out", tmp_path / "f" / "r")
    assert res.exit_code == 2 and "Traceback" not in res.output, res.output
    assert res.output.strip().splitlines()[-1] == f"error: {tmp_path / 'f'}: File exists"


def test_a_report_into_its_replay_folder_is_refused(dataset, tmp_path):
    assert run("replay", dataset, "--segmenter", "logged", "--out", tmp_path / "r").exit_code == 0
    for command in (["report", "--by", "theta", "--out"], ["view", "--save"]):
        res = run(command[0], tmp_path / "r", *command[1:], tmp_path / "r" / "x", "--force")
        assert res.exit_code == 2 and "outside the inputs" in res.output, res.output
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == [
        "run.json",
        "steps.parquet",
        "trials.csv",
    ]


def test_concurrent_writers_one_wins_nothing_mixed(tmp_path):
    """Eight writers of one folder at once, without force: exactly one succeeds, the
    others fail with one line, and the folder holds the winner's files only."""
    out, results = tmp_path / "out", {}

    def writer(n: int) -> None:
        def fill(tmp: Path) -> None:
            (tmp / f"from-{n}").write_text(str(n))
            time.sleep(0.05)
            (tmp / "who").write_text(str(n))

        try:
            write_dir(out, False, fill)
            results[n] = "won"
        except MtsError as err:
            results[n] = str(err)

    threads = [threading.Thread(target=writer, args=(n,)) for n in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    winners = [n for n, r in results.items() if r == "won"]
    assert len(winners) == 1, results
    assert all("exists" in r for n, r in results.items() if n not in winners)
    w = winners[0]
    assert sorted(p.name for p in out.iterdir()) == sorted(["who", f"from-{w}"])
    assert (out / "who").read_text() == str(w)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no lock or temp left


@pytest.mark.slow
def test_two_replays_of_one_out(small_dataset, tmp_path):
    """Two real replay processes started together: one writes, the other exits 2."""
    cmd = [sys.executable, "-m", "mts_eval", "replay", str(small_dataset), "--segmenter"]
    cmd += ["logged", "--out", str(tmp_path / "r")]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE) for _ in "ab"]
    codes = sorted(p.wait(timeout=120) for p in procs)
    assert codes == [0, 2]
    n_trials = len(read_manifest(small_dataset / "manifest.toml")[1])
    assert len(pd.read_csv(tmp_path / "r" / "trials.csv")) == n_trials
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]


@pytest.mark.slow
@pytest.mark.parametrize("to", ["process", "group"])
def test_sigterm_during_simulate_then_resume(sim_dataset, tmp_path, to):
    """SIGTERM mid-run leaves finished recordings and no partial file; --resume finishes
    with the numbers of an uninterrupted run (the seed fixes every scene): those of the
    shared dataset, simulated with the same settings. Sent to the process group (as
    ``timeout`` and batch systems send it), it reaches the worker processes too, which end
    as the command does: no traceback (an idle worker printed one until session 23), no
    partial file."""
    out = tmp_path / "s"
    args = ["simulate", str(out), "--grid", "real", "--trials", "4", "--seed", "3"]
    jobs = ["--jobs", "2" if to == "group" else "1"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "mts_eval", *args, *jobs],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    rec = out / "recordings"
    deadline = time.time() + 120
    while not (rec.exists() and len(list(rec.glob("t*"))) >= 2) and time.time() < deadline:
        time.sleep(0.1)
    if to == "group":
        os.killpg(proc.pid, signal.SIGTERM)
    else:
        proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "--resume" in err and "Traceback" not in err, err
    assert not (out / "manifest.toml").exists()
    assert not list(rec.glob(".*"))  # no partial recording
    kept = len(list(rec.glob("t*")))
    assert 2 <= kept < 8
    (rec / ".t0002-naive.bag.partial").write_bytes(b"left by a killed run")
    damaged = sorted(rec.glob("t*"))[0]  # one byte changed: not the recording written
    data = bytearray(damaged.read_bytes())
    data[len(data) // 2] ^= 0xFF
    damaged.write_bytes(bytes(data))
    res = run(*args, "--resume")
    assert res.exit_code == 0 and f"resumed: {kept - 1} of 8" in res.output, res.output
    assert not list(rec.glob(".*")) and not (out / ".progress").exists()
    resumed, direct = (pd.read_csv(d / "summary.csv") for d in (out, sim_dataset))
    pd.testing.assert_frame_equal(resumed, direct)
    res = run(*args, "--resume")
    assert res.exit_code == 2 and "nothing to resume" in res.output


def test_simulate_refuses_a_used_folder(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "mine.txt").write_text("keep")
    res = run("simulate", tmp_path / "x", "--grid", "real", "--trials", "1")
    assert res.exit_code == 2 and "not empty" in res.output
    assert sorted(p.name for p in (tmp_path / "x").iterdir()) == ["mine.txt"]


@pytest.mark.parametrize(
    ("option", "said"),
    [
        (("--segmenter", "hsv-threshold:blur=4"), "blur must be odd"),
        (("--segmenter", "nope"), "unknown segmenter 'nope'"),
        (("--geometry", "nope"), "unknown geometry 'nope'"),
        (("--method", "single-view"), "an estimator goes with the single-view method"),
    ],
)
def test_a_simulation_with_a_bad_setting_begins_nothing(tmp_path, option, said):
    """A bad segmenter left OUT begun (recordings/, simulation.json): the same command,
    corrected, then found the folder used."""
    res = run("simulate", tmp_path / "x", "--grid", "real", "--trials", "1", *option)
    assert res.exit_code == 2 and said in res.output and not (tmp_path / "x").exists()


def test_a_simulation_is_resumed_only_by_the_code_that_began_it(tmp_path, monkeypatch):
    """--resume kept the recordings made so far whatever code made them (the version
    number does not change with the code): a dataset could mix two simulators, unsaid.
    Now simulation.json holds a digest of mts-eval's files, and resuming with another is
    refused."""
    import json

    from mts_eval.fileio import code_digest
    from mts_eval.sim import run as sim_run

    out = tmp_path / "s"
    settings = {"grid": "real", "code": code_digest()}
    sim_run._start(out, settings, resume=False)
    assert json.loads((out / "simulation.json").read_text())["code"] == settings["code"]
    sim_run._start(out, settings, resume=True)  # the same code: it goes on
    with pytest.raises(MtsError, match=r"code has changed since .* simulate into a new folder"):
        sim_run._start(out, {**settings, "code": "0" * 64}, resume=True)
    for key, other in (("grid", "table2"), ("seed", 1)):  # every setting, each one
        with pytest.raises(MtsError, match=f"resuming: {key} was .* now {other!r}"):
            sim_run._start(out, {**settings, key: other}, resume=True)


def test_a_simulation_is_resumed_only_with_the_grid_that_began_it(tmp_path):
    """simulation.json held the names of the files its settings name only (a grid or
    array file, a model): one edited between a run and its --resume gave a dataset of two
    set-ups, unsaid. Now it holds their SHA-256."""
    grid = tmp_path / "g.toml"
    grid.write_text(GRID + "trials = 2\n")
    out = tmp_path / "s"
    assert run("simulate", out, "--grid", grid, "--trials", "1").exit_code == 0
    (out / "manifest.toml").unlink()  # as if interrupted before the manifest
    grid.write_text(GRID.replace("occluder_z = [0.02]", "occluder_z = [0.05]") + "trials = 2\n")
    res = run("simulate", out, "--grid", grid, "--trials", "1", "--resume")
    assert res.exit_code == 2 and f"{grid} has changed since {out} was begun" in res.output
    from mts_eval.fileio import spec_files

    named = [tmp_path / n for n in ("arr.toml", "pepper.toml", "model.toml")]
    for f in named:
        f.write_text(f.name)
    specs = ["real", f"{named[0]}:cameras=plus", f"rotated-hsv-gaussian:model={named[1]}"]
    specs += [f"mask-moments:model={named[2]}", None]
    assert sorted(spec_files(specs)) == sorted(map(str, named))


RIG = """name = "mine"
geometry = "harvey-2019"
n_cameras = 9
camera_topics = ["/cam_{i}/image"]
[pose]
source = "tf"
parent = "a"
child = "b"
"""


@pytest.mark.parametrize(
    "edit, message",
    [
        (("n_cameras = 9", 'n_cameras = "nine"'), "'n_cameras' must be an integer"),
        (('["/cam_{i}/image"]', '"/cam_{i}/image"'), "'camera_topics' must be a list of strings"),
        (("{i}", "{j}"), "uses {j}; only {i}"),
        (("n_cameras = 9", "n_cameras = 5"), "has 9 cameras, n_cameras is 5"),
        (("n_cameras = 9", "n_cameras = 9\nsync_tolerence = 0.1"), "did you mean 'sync_tolerance'"),
        (("n_cameras = 9", "n_cameras = 9\nsync_tolerance = -1"), "sync_tolerance must be >= 0"),
        (('"harvey-2019"', '"harvy-2019"'), "harvy-2019"),
        (("n_cameras = 9\n", ""), "'n_cameras' is missing"),
        (('child = "b"\n', ""), "a tf pose source needs parent and child frames"),
        (('parent = "a"\n', ""), "a tf pose source needs parent and child frames"),
        (('source = "tf"', 'source = "topic"'), "a topic pose source needs topic"),
        (
            ("n_cameras = 9", "n_cameras = 9\nsync_tolerance = true"),
            "'sync_tolerance' must be a number",
        ),
        (('["/cam_{i}/image"]', "[1]"), "'camera_topics' must be a list of strings, got [1]"),
    ],
)
def test_rig_profile_errors_name_the_key(tmp_path, edit, message):
    path = tmp_path / "mine.toml"
    path.write_text(RIG.replace(*edit))
    with pytest.raises(MtsError, match=r"rig profile .*mine\.toml") as err:
        get_rig(str(path))
    assert message in str(err.value)


def test_a_bad_manifest_rig_fails_before_any_trial(dataset, tmp_path):
    """Every trial takes the manifest's rig: a bad one is one error, not one per trial."""
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "bad-rig.toml").write_text(RIG.replace("n_cameras = 9", "n_cameras = 5"))
    text = (dataset / "manifest.toml").read_text().replace('"harvey-2019"', '"bad-rig.toml"')
    text = text.replace('recording = "', f'recording = "{dataset}/')
    (tmp_path / "m" / "manifest.toml").write_text(text)
    res = run("replay", tmp_path / "m", "--segmenter", "logged", "--out", tmp_path / "r")
    assert res.exit_code == 2 and res.output.count("n_cameras is 5") == 1, res.output
    assert "failed:" not in res.output and not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    "line, message",
    [
        ('nmae = "x"', "unknown key 'nmae'; did you mean 'name'?"),
        ("seed = 1.5", "'seed' must be an integer"),
    ],
)
def test_manifest_header_errors(tmp_path, line, message):
    (tmp_path / "manifest.toml").write_text(f'{line}\n[[trials]]\nrecording = "a.bag"\n')
    with pytest.raises(MtsError, match=message):
        read_manifest(tmp_path / "manifest.toml")


@pytest.mark.parametrize(
    "entry, message",
    [
        (
            'recording = "a.bag"\nmethd = "naive"',
            "trial #0: unknown key 'methd'; did you mean 'method'",
        ),
        ('recording = "a.bag"\nmethod = "greedy"', "method must be one of"),
        ('recording = "a.bag"\ncondition = 3', "'condition' must be a table"),
        ('trial_id = "x"', "has no 'recording'"),
    ],
)
def test_manifest_trial_errors(tmp_path, entry, message):
    (tmp_path / "manifest.toml").write_text(f'name = "x"\n[[trials]]\n{entry}\n')
    with pytest.raises(MtsError, match=message):
        read_manifest(tmp_path / "manifest.toml")


@pytest.mark.parametrize(
    "args",
    [["replay", "--bogus"], ["nope"], ["replay", "x", "--gradient", "zz", "--out", "y"]],
)
def test_usage_errors_are_one_line(args):
    res = subprocess.run([sys.executable, "-m", "mts_eval", *args], capture_output=True, text=True)
    assert res.returncode == 2 and res.stdout == ""
    assert res.stderr.startswith("error: ") and len(res.stderr.splitlines()) == 1, res.stderr


GRID = """geometry = "harvey-2019"
theta = [0.0]
w = [[1.0, 0.0]]
r = [0.05]
sigma = [0.0]
target_y = [0.0]
target_z = [0.0]
occluder_y = [0.0]
occluder_z = [0.02]
"""


RANDOM = GRID.replace("theta = [0.0]", "theta = [-45.0, 45.0]") + "random = true\n"
for _key in ("target_y", "target_z", "occluder_y"):
    RANDOM = RANDOM.replace(f"{_key} = [0.0]", f"{_key} = [-0.01, 0.01]")
RANDOM = RANDOM.replace("occluder_z = [0.02]", "occluder_z = [0.02, 0.03]")


@pytest.mark.parametrize(
    "text, message",
    [
        ("trials = [\n", "TOMLDecodeError"),
        (GRID.replace('geometry = "harvey-2019"\n', ""), "'geometry' is missing"),
        (GRID.replace("occluder_z = [0.02]", "occluder_z = []"), "'occluder_z' is empty"),
        (GRID + "trails = 3\n", "unknown key 'trails'; did you mean 'trials'?"),
        (GRID.replace("theta = [0.0]", 'theta = "0"'), "'theta' must be an array"),
        # TOML reads nan and inf: a theta of nan ran trials that never moved, unsaid
        (GRID.replace("theta = [0.0]", "theta = [nan]"), "'theta' must hold finite numbers"),
        (GRID.replace("theta = [0.0]", 'theta = ["a"]'), "'theta' must hold finite numbers"),
        (GRID + "eps = inf\n", "'eps' must hold finite numbers"),
        (GRID.replace("w = [[1.0, 0.0]]", "w = [[1.0]]"), "'w' must be a list of pairs"),
        # a random grid draws from [low, high]: three values or a target_yz list crashed
        (RANDOM.replace("[-0.01, 0.01]", "[-0.1, 0.0, 0.1]", 1), "draws target_y from [low"),
        (RANDOM.replace("theta = [-45.0, 45.0]", "theta = [45.0, -45.0]"), "draws theta from"),
        (RANDOM + "factorial = true\n", "a grid is random or factorial, not both"),
        (
            RANDOM.replace("target_y = [-0.01, 0.01]\ntarget_z = [-0.01, 0.01]", "")
            + "target_yz = [[0.0, 0.0]]\n",
            "draws target_y from [low, high]",
        ),
    ],
)
def test_a_bad_grid_file_is_one_line_and_nothing_is_made(tmp_path, text, message):
    (tmp_path / "g.toml").write_text(text)
    res = run("simulate", tmp_path / "out", "--grid", tmp_path / "g.toml")
    assert res.exit_code == 2 and message in res.output, res.output
    assert res.output.count("error:") == 1 and not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("grid", "said"),
    [
        ("log_tau=-10:-5:0", "no values"),  # swept nothing, ranked a setting of log_tau NaN
        ("log_tau=nan,-20", "a value is not finite"),  # a threshold no pixel passes
        ("log_tau=-20:inf:3", "a value is not finite"),
    ],
)
def test_sweep_refuses_an_empty_or_not_finite_grid(dataset, tmp_path, grid, said):
    res = run("sweep", dataset, "--grid", grid, "--out", tmp_path / "s")
    assert res.exit_code == 2 and said in res.output and not (tmp_path / "s").exists()


@pytest.mark.parametrize("content", ["", "trial,method\n"])
def test_report_on_a_replay_folder_without_trials(dataset, tmp_path, content):
    assert run("replay", dataset, "--segmenter", "logged", "--out", tmp_path / "r").exit_code == 0
    (tmp_path / "r" / "trials.csv").write_text(content)
    res = run("report", tmp_path / "r", "--by", "theta", "--out", tmp_path / "rep")
    assert res.exit_code == 2 and "replay folder" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "rep").exists()


def test_help_imports_no_heavy_library():
    """--help answers without importing numpy, pandas, rerun or the replay engine (which
    took seconds); the speed itself is measured by make bench (cli_help_ms)."""
    code = (
        "import sys; from click.testing import CliRunner; from mts_eval.cli import main; "
        "r = CliRunner().invoke(main, ['--help']); "
        "r2 = CliRunner().invoke(main, ['replay', '-h']); "
        "assert r.exit_code == 0 and r2.exit_code == 0, (r.output, r2.output); "
        "heavy = {'numpy', 'pandas', 'rerun', 'matplotlib', 'mts_eval.replay', 'pinocchio'}; "
        "print(sorted(heavy & set(sys.modules)))"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.strip() == "[]", (res.stdout, res.stderr)


def test_a_digest_is_kept_only_while_its_files_are_unchanged(tmp_path, monkeypatch):
    """A settled file is hashed once per process; rewritten in place with its size and
    modification time kept, it is hashed again (its change time moved) and its new digest
    given. A file changed within the last seconds is never kept (a change in the same
    clock tick would keep every time)."""
    from mts_eval import fileio

    hashed = []
    real_sha256, rewritten = hashlib.sha256, (100, hashlib.sha256(b"b" * 100).hexdigest())
    monkeypatch.setattr(fileio.hashlib, "sha256", lambda: hashed.append(1) or real_sha256())
    fresh = tmp_path / "fresh.bin"
    fresh.write_bytes(b"a" * 100)
    assert digest(fresh) == digest(fresh) and len(hashed) == 2  # just written: not kept
    f = tmp_path / "x.bin"
    f.write_bytes(b"a" * 100)
    real_now = time.time_ns
    monkeypatch.setattr(fileio.time, "time_ns", lambda: real_now() + 10**10)  # settled
    hashed.clear()
    first = digest(f)
    assert digest(f) == first and digest(tmp_path)[1] == digest(tmp_path)[1]
    assert len(hashed) == 2  # the file once, the folder once
    st = f.stat()
    time.sleep(0.05)  # past the clock's tick
    f.write_bytes(b"b" * 100)
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert f.stat().st_mtime_ns == st.st_mtime_ns and f.stat().st_size == st.st_size
    assert digest(f) == rewritten != first


def test_digest_of_a_file_and_of_a_folder(tmp_path):
    """The digest run.json records and a resumed simulation trusts: a file's is its
    sha256sum; the same bytes give the same digest (also under another path), one changed
    byte or a renamed file inside a folder another."""
    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        (d / "sub").mkdir(parents=True)
        (d / "x.db3").write_bytes(b"\x00\x01" * 1000)
        (d / "sub" / "metadata.yaml").write_text("version: 8\n")
    assert digest(a) == digest(b) and digest(a / "x.db3") == digest(b / "x.db3")
    assert digest(a) != digest(a / "x.db3")
    assert digest(a / "x.db3") == (2000, hashlib.sha256(b"\x00\x01" * 1000).hexdigest())
    assert digest(a)[0] == 2011
    (b / "sub" / "metadata.yaml").rename(b / "sub" / "metadata.yml")
    assert digest(a) != digest(b)
    before = digest(a / "x.db3")
    (a / "x.db3").write_bytes(b"\x00\x01" * 999 + b"\x00\x00")
    assert digest(a / "x.db3") != before


def test_the_code_digest_changes_with_the_code_and_not_with_its_caches(tmp_path):
    """run.json's ``code``: the package's sources and data by name and bytes. One changed
    byte or a renamed module gives another digest; a compiled cache beside them (Python's
    .pyc, numba's .nbi/.nbc) does not, and the installed package's is that of its files."""
    import shutil

    from mts_eval.fileio import PACKAGE_ROOT, code_digest

    pkg = tmp_path / "pkg"
    shutil.copytree(PACKAGE_ROOT, pkg, ignore=shutil.ignore_patterns("__pycache__"))
    assert code_digest(pkg) == code_digest() and len(code_digest()) == 64
    (pkg / "__pycache__").mkdir(exist_ok=True)
    for cache in ("fileio.cpython-311.pyc", "colour_table._mask_many-440.py311.nbi"):
        (pkg / "__pycache__" / cache).write_bytes(b"compiled")
    assert code_digest(pkg) == code_digest()
    source = pkg / "method" / "stopping.py"
    source.write_text(source.read_text() + "\n")
    changed = code_digest(pkg)
    assert changed != code_digest()
    source.rename(pkg / "method" / "stopping2.py")
    assert code_digest(pkg) not in (changed, code_digest())


def test_bench_json_says_which_code_on_which_machine_measured_it():
    """``make bench`` keeps, beside its figures, the code digest, versions and machine."""
    from importlib.metadata import version

    from mts_eval.bench.__main__ import made_by
    from mts_eval.fileio import code_digest
    from mts_eval.parallel import usable_cores

    made = made_by()
    assert made["code"] == code_digest() and made["cores"] == usable_cores()
    assert made["versions"]["numpy"] == version("numpy") and made["processor"]
    assert made["command"][:3] == ["python", "-m", "mts_eval.bench"]


def _square_unless(task):
    """A task's square; task 3 kills its own process (what the out-of-memory killer or a
    crash in a native library does), task 5 exits without a result, task 8 raises."""
    if task == 3:
        os.kill(os.getpid(), signal.SIGKILL)
    if task == 5:
        os._exit(7)
    if task == 8:
        raise ValueError("a bug in the task")
    return task * task


def test_a_worker_process_that_dies_takes_no_other_task_with_it():
    """Without the isolation, a process pool that loses a worker fails every unfinished
    task with a traceback (BrokenProcessPool): a 12-trial replay --jobs 2 wrote nothing."""
    from mts_eval.parallel import parallel_map

    told = []  # what the progress callback is told: each finished task, out of all
    got = parallel_map(
        _square_unless,
        list(range(8)),
        2,
        died=lambda t, why: (t, why),
        progress=lambda *a: told.append(a),
    )
    assert told == [(k, 8) for k in range(1, 9)]
    assert [g for k, g in enumerate(got) if k not in (3, 5)] == [0, 1, 4, 16, 36, 49]
    assert got[3] == (
        3,
        "its process was killed by SIGKILL (the kernel's out-of-memory killer sends it)",
    )
    assert got[5] == (5, "its process exited with status 7 before it gave a result")
    with pytest.raises(MtsError, match=r"worker process died \(its process was killed by SIGKILL"):
        parallel_map(_square_unless, [1, 3, 4], 2)
    with pytest.raises(ValueError, match="a bug in the task"):  # raised as a pool raises it
        parallel_map(_square_unless, [1, 3, 8], 2, died=lambda t, why: None)
    told.clear()
    assert parallel_map(_square_unless, [1, 2, 4], 1, progress=lambda *a: told.append(a)) == [
        1,
        4,
        16,
    ]
    assert told == [(1, 3), (2, 3), (3, 3)]


def _signalled_while_writing(task):
    """Task 1 is sent ``signum`` (SIGTERM by a pool ending its workers, or either signal
    to the process group: Ctrl-C, ``timeout``, a batch system) while it holds a temporary
    file, which it removes as it unwinds; the others give their number."""
    n, folder, signum = task
    if n == 1:
        tmp = Path(folder) / f"partial-{os.getpid()}"
        tmp.write_text("")
        try:
            os.kill(os.getpid(), signum)
            time.sleep(10)
        finally:
            tmp.unlink()
    return n


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_worker_ended_by_a_signal_unwinds_and_fails_only_its_task(tmp_path, capfd, signum):
    """The CLI makes SIGTERM a KeyboardInterrupt (to remove its outputs), and forked
    workers inherited it: a worker sent SIGTERM gave the interrupt back as its task's
    result, so the whole batch stopped as on Ctrl-C, and the worker lived on (on Python
    3.12 a broken pool then waited for it forever). Now the worker's task unwinds, the
    worker ends, and only its task fails; nothing is left behind and nothing printed (an
    idle worker printed a traceback on Ctrl-C)."""
    from mts_eval.cli import _interrupt
    from mts_eval.parallel import parallel_map

    before = signal.signal(signal.SIGTERM, _interrupt)  # as every command runs
    try:
        tasks = [(n, str(tmp_path), signum) for n in range(4)]
        got = parallel_map(_signalled_while_writing, tasks, 2, died=lambda t, why: why)
    except KeyboardInterrupt:
        pytest.fail("a worker's signal stopped the batch as a Ctrl-C")
    finally:
        signal.signal(signal.SIGTERM, before)
    assert got == [0, f"its process was killed by {signal.Signals(signum).name}", 2, 3]
    assert list(tmp_path.iterdir()) == []
    err = capfd.readouterr().err  # a worker's traceback begins "Process ForkProcess-1:"
    assert "Process " not in err and "_Ended" not in err and "KeyboardInterrupt" not in err


def test_a_replay_whose_worker_dies_lists_that_trial_and_writes_the_others(
    small_dataset, tmp_path, monkeypatch
):
    """One recording that kills the process reading it (forked workers inherit the patch)
    is one failure line naming it; the other trials are replayed and written."""
    from mts_eval.replay import batch

    real = batch.extract

    def extract(inp, *args, **kw):
        if inp.path.name == "t0001-naive.bag":
            os.kill(os.getpid(), signal.SIGKILL)
        return real(inp, *args, **kw)

    monkeypatch.setattr(batch, "extract", extract)
    res = run(
        "replay", small_dataset, "--segmenter", "logged", "--jobs", "2", "--out", tmp_path / "r"
    )
    assert res.exit_code == 1, res.output
    assert (
        "t0001-naive.bag: the process reading it died: its process was killed by SIGKILL"
        in res.output
    )
    assert "Traceback" not in res.output
    trials = pd.read_csv(tmp_path / "r" / "trials.csv")
    assert sorted(trials["trial"]) == ["t0000-3dmts", "t0000-naive", "t0001-3dmts"]
    failed = pd.read_csv(tmp_path / "r" / "failures.csv")
    assert failed["stage"].tolist() == ["process"]


def test_a_worker_killed_once_costs_no_trial_and_is_said(small_dataset, tmp_path, monkeypatch):
    """A worker killed from outside (the out-of-memory killer picks a process, not a
    trial): the trials it took with it run again and all are replayed, with the same
    numbers, and a warning line (and run.json) says so, the machine may be short of
    memory."""
    from mts_eval.replay import batch

    real, marker = batch.extract, tmp_path / "killed"

    def extract(inp, *args, **kw):
        if inp.path.name == "t0001-naive.bag" and not marker.exists():
            marker.write_text("")
            os.kill(os.getpid(), signal.SIGKILL)
        return real(inp, *args, **kw)

    monkeypatch.setattr(batch, "extract", extract)
    common = [small_dataset, "--segmenter", "logged"]
    res = run("replay", *common, "--jobs", "2", "--out", tmp_path / "r")
    assert res.exit_code == 0, res.output
    assert "warning: a worker process died with " in res.output
    said = json.loads((tmp_path / "r" / "run.json").read_text())["warnings"]
    assert any("they were run again" in w for w in said)
    again = pd.read_csv(tmp_path / "r" / "trials.csv")
    assert run("replay", *common, "--out", tmp_path / "s").exit_code == 0
    pd.testing.assert_frame_equal(again, pd.read_csv(tmp_path / "s" / "trials.csv"))
    from mts_eval import sweep

    marker.unlink()  # a sweep says it too
    monkeypatch.setattr(sweep, "extract", extract)
    res = run("sweep", *common, "--grid", "eps=1,2", "--jobs", "2", "--out", tmp_path / "w")
    assert res.exit_code == 0 and "warning: a worker process died with " in res.output


def test_a_simulation_whose_worker_dies_is_resumed(tmp_path, monkeypatch):
    """A scene whose process dies stops the simulation with one line after the others
    finish; --resume simulates only that one."""
    from mts_eval.sim import run as sim_run

    real = sim_run.simulate_trial

    def simulate_trial(spec, method, *args, **kw):
        if method == "naive" and os.environ.get("KILL_NAIVE"):
            os.kill(os.getpid(), signal.SIGKILL)
        return real(spec, method, *args, **kw)

    monkeypatch.setattr(sim_run, "simulate_trial", simulate_trial)
    monkeypatch.setenv("KILL_NAIVE", "1")
    args = ["simulate", tmp_path / "s", "--grid", "real", "--trials", "1", "--jobs", "2"]
    res = run(*args)
    assert res.exit_code == 2, res.output
    assert "1 simulation(s) lost their process (t0000-naive: its process was killed" in res.output
    assert "the 1 finished are kept" in res.output and "--resume" in res.output
    monkeypatch.delenv("KILL_NAIVE")
    res = run(*args, "--resume")
    assert res.exit_code == 0 and "resumed: 1 of 2" in res.output, res.output
    marker = tmp_path / "killed"  # killed once from outside: run again, and said

    def killed_once(spec, method, *args, **kw):
        if method == "naive" and not marker.exists():
            marker.write_text("")
            os.kill(os.getpid(), signal.SIGKILL)
        return real(spec, method, *args, **kw)

    monkeypatch.setattr(sim_run, "simulate_trial", killed_once)
    res = run("simulate", tmp_path / "t", *args[2:])
    assert res.exit_code == 0 and "warning: a worker process died with " in res.output


def test_a_dask_task_whose_workers_die_is_listed_and_the_others_go_on():
    """On Dask a task whose workers die is given to another until the scheduler's
    allowed-failures are spent, then its future raises KilledWorker: that task is
    ``died``'s and the others' results come through (a client whose futures do so, as a
    local cluster takes seconds to start)."""
    from types import SimpleNamespace

    distributed = pytest.importorskip("distributed")
    from mts_eval.parallel import _dask_results

    class Future:
        def __init__(self, task):
            self.task = task

        def result(self):
            if self.task == 3:
                raise distributed.KilledWorker(3, SimpleNamespace(address="tcp://w"), 3)
            return self.task * self.task

    client = SimpleNamespace(map=lambda fn, tasks, pure: [Future(t) for t in tasks])
    got = list(_dask_results(client, _square_unless, [0, 1, 3, 4], lambda t, why: (t, why)))
    assert got == [0, 1, (3, "the Dask workers running it died (allowed-failures reached)"), 16]
    with pytest.raises(MtsError, match="the Dask workers running it died"):
        list(_dask_results(client, _square_unless, [3], None))


def _mark(task):
    """Write the task's marker file after a fifth of a second."""
    folder, k = task
    time.sleep(0.2)
    (folder / f"{k}.done").write_text("")
    return k


def test_an_interrupted_pool_runs_no_more_tasks(tmp_path):
    """Ctrl-C or SIGTERM while trials run in processes stops the batch: the tasks no
    worker has begun are cancelled (they ran on to the end of a 20-task batch before)."""
    from mts_eval.parallel import parallel_map

    def interrupt(done, total):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        parallel_map(_mark, [(tmp_path, k) for k in range(20)], 2, progress=interrupt)
    time.sleep(1.0)  # any task still going would have written its marker by now
    # the two first, those running and those queued for a worker (7 here), not all 20
    assert len(list(tmp_path.glob("*.done"))) <= 12


def test_a_file_written_meanwhile_by_another_process_is_not_replaced(tmp_path, monkeypatch):
    """Between the check that the output is absent and the write, another process writes
    it: without force the write refuses (the link does not replace), keeping the other's
    bytes and leaving no temporary file; with force it replaces."""
    import tempfile

    from mts_eval import fileio
    from mts_eval.errors import OutputExistsError

    out = tmp_path / "table.csv"
    real = tempfile.mkstemp

    def racing(*args, **kwargs):
        out.write_bytes(b"theirs")
        return real(*args, **kwargs)

    monkeypatch.setattr(fileio.tempfile, "mkstemp", racing)
    with pytest.raises(OutputExistsError, match="written meanwhile by another process"):
        fileio.atomic_write_bytes(out, b"ours")
    assert out.read_bytes() == b"theirs" and sorted(tmp_path.iterdir()) == [out]
    fileio.atomic_write_bytes(out, b"ours", force=True)
    assert out.read_bytes() == b"ours" and sorted(tmp_path.iterdir()) == [out]


def test_a_result_the_pool_can_no_longer_give_is_a_broken_pool():
    """A pool whose manager thread ended without settling a task's future (CPython 3.11
    once left a pool so after a worker died, and the suite hung): the wait ends as a
    broken pool, whose tasks are run again alone; a settled future gives its result."""
    import threading
    from concurrent.futures import Future
    from concurrent.futures.process import BrokenProcessPool
    from types import SimpleNamespace

    from mts_eval.parallel import _result

    ended = threading.Thread(target=lambda: None)
    ended.start()
    ended.join()
    pool = SimpleNamespace(_executor_manager_thread=ended)
    with pytest.raises(BrokenProcessPool):
        _result(Future(), pool, poll_s=0.01)
    done = Future()
    done.set_result(4)
    assert _result(done, pool, poll_s=0.01) == 4
    running = threading.Thread(target=time.sleep, args=(0.3,))
    running.start()
    late = Future()
    threading.Timer(0.1, late.set_result, (9,)).start()
    assert _result(late, SimpleNamespace(_executor_manager_thread=running), poll_s=0.01) == 9
