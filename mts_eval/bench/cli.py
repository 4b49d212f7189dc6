"""How fast the command line answers: ``mts-eval --help`` as a whole process."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from mts_eval.bench.common import Figures, figure


def _wall_ms(args: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(args, check=True, capture_output=True)
    return (time.perf_counter() - t0) * 1000


def run() -> Figures:
    """Best of five: ``mts-eval --help`` and ``mts-eval replay --help``, and a bare
    ``python -c pass`` as the reference (interpreter start-up alone)."""
    exe = Path(sys.executable).with_name("mts-eval")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "mts_eval"]
    help_ms = min(_wall_ms([*cmd, "--help"]) for _ in range(5))
    sub_ms = min(_wall_ms([*cmd, "replay", "--help"]) for _ in range(5))
    bare_ms = min(_wall_ms([sys.executable, "-c", "pass"]) for _ in range(5))
    return {
        "cli_help_ms": figure(help_ms, "ms", "<= 500"),
        "cli_replay_help_ms": figure(sub_ms, "ms", "<= 500"),
        "cli_help_vs_bare_python": figure(help_ms / bare_ms, "x", "none set"),
    }
