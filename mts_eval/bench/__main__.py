"""``python -m mts_eval.bench --out reports/bench.json``: run every benchmark."""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

from mts_eval.bench import cli, imports, kinematics, pipeline, segment
from mts_eval.bench.common import Figures, figure, fix_allocator
from mts_eval.fileio import atomic_write_text
from mts_eval.parallel import usable_cores
from mts_eval.report.outputs import provenance

BENCHMARKS = [cli.run, kinematics.run, segment.run, imports.run, pipeline.run]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("reports/bench.json"))
    args = parser.parse_args()
    threshold = fix_allocator()
    figures: Figures = {
        "malloc_mmap_threshold_mib": figure(
            threshold, "MiB", "fixed (0: not glibc, left dynamic): references independent of order"
        )
    }
    for bench in BENCHMARKS:
        figures.update(bench())
    for key, fig in sorted(figures.items()):
        print(f"{key:28s} {fig['value']:>12g} {fig['unit']:8s} goal {fig['goal']}")
    doc = {**figures, "run": made_by()}
    atomic_write_text(args.out, json.dumps(doc, indent=2, sort_keys=True) + "\n", force=True)
    print(f"wrote {args.out}")


def made_by() -> dict[str, object]:
    """What measured the figures (bench.json's ``run``): the code (``code_digest``),
    versions and Python, as a run.json records them, and the machine's usable cores and
    processor (the figures are ratios, but which hold depends on the machine)."""
    made = provenance({}, [])
    del made["parameters"], made["inputs"]
    command = ["python", "-m", "mts_eval.bench", *sys.argv[1:]]
    return made | {"command": command, "cores": usable_cores(), "processor": _processor()}


def _processor() -> str:
    """The CPU model Linux names (``/proc/cpuinfo``), else the platform's word for it."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


if __name__ == "__main__":
    main()
