"""Fixtures shared by the test modules."""

import os

import pytest
from click.testing import CliRunner

from mts_eval.cli import main
from mts_eval.fileio import exclusive

# Commands run in the test's process unless a test asks for --jobs (by default they use
# every usable core): the coverage of what they run is measured, and the two xdist
# workers do not each start a pool.
os.environ.setdefault("MTS_EVAL_JOBS", "1")
# and on one thread (by default as many as the cores): the two workers' commands would
# each run two threads on the two cores; a test of --threads gives it
os.environ.setdefault("MTS_EVAL_THREADS", "1")


@pytest.fixture(scope="session")
def sim_dataset(tmp_path_factory):
    """Four 'real'-grid scenes, both methods, sigma = 0 (ROS 1 bags written by simulate):
    the dataset of every test that only reads one. It is simulated once per test run,
    also when xdist's workers share the run (the first to take the lock makes it), so no
    test may write into it."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # the folder every worker's base lies in
    out = root / "shared" / "real"
    with exclusive(out.parent / "made"):
        if not (out / "manifest.toml").exists():
            args = ["simulate", str(out), "--grid", "real", "--trials", "4", "--seed", "3"]
            res = CliRunner().invoke(main, [*args, "--jobs", "2"])
            assert res.exit_code == 0, res.output
    return out


@pytest.fixture(scope="session")
def small_dataset(sim_dataset, tmp_path_factory):
    """The shared dataset's first two scenes (both methods): a manifest beside it naming
    four of its recordings, for tests whose subject is not the number of trials."""
    from mts_eval.layout.manifest import read_manifest, write_manifest

    header, trials = read_manifest(sim_dataset / "manifest.toml")
    out = tmp_path_factory.mktemp("small") / "small"
    entries = [
        {"recording": str(t.path), **t.overrides}
        for t in trials
        if str(t.overrides.get("trial_id", "")).startswith(("t0000-", "t0001-"))
    ]
    assert len(entries) == 4
    write_manifest(out / "manifest.toml", {**header, "name": "small"}, entries)
    return out
