"""``python -m mts_eval.bench --out reports/bench.json``: run every benchmark."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from mts_eval.bench import cli, imports, kinematics, pipeline, segment
from mts_eval.bench.common import Figures, figure, fix_allocator
from mts_eval.fileio import atomic_write_text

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
    atomic_write_text(args.out, json.dumps(figures, indent=2, sort_keys=True) + "\n", force=True)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
