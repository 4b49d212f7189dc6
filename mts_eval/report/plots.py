"""Static plots written beside tables (matplotlib, headless)."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd

from mts_eval.fileio import atomic_write_bytes


def save_figure(fig: plt.Figure, path: Path, force: bool = False) -> None:
    """Render ``fig`` as PNG and write it atomically."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue(), force)


def precision_recall_plot(table: pd.DataFrame, path: Path, title: str, force: bool) -> None:
    """Precision against recall over the tau grid, each point labelled with log tau."""
    fig, ax = plt.subplots(figsize=(5, 4))
    ax.plot(table["recall"], table["precision"], "o-", ms=3)
    best = table["iou"].idxmax() if table["iou"].notna().any() else None
    if best is not None:
        row = table.loc[best]
        ax.plot(
            row["recall"],
            row["precision"],
            "r*",
            ms=12,
            label=f"best IoU {row['iou']:.3f} at log tau {row['log_tau']:.2f}",
        )
        ax.legend(loc="lower left")
    ax.set(xlabel="recall", ylabel="precision", xlim=(0, 1.02), ylim=(0, 1.02), title=title)
    ax.grid(alpha=0.3)
    save_figure(fig, path, force)
