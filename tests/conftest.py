"""Fixtures shared by the test modules."""

import os

import pytest
from click.testing import CliRunner

from mts_eval.cli import main
from mts_eval.fileio import exclusive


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
