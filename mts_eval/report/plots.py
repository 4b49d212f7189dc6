"""Static plots written beside tables (matplotlib, headless)."""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg

from mts_eval.fileio import atomic_write_bytes


def _fmt(v: Any) -> str:
    return f"{v:g}" if isinstance(v, int | float) else str(v)


DPI, PAD_INCHES = 120, 0.1


def save_figure(fig: plt.Figure, path: Path, force: bool = False) -> None:
    """Render ``fig`` as PNG cut to what it draws plus ``PAD_INCHES`` (the padding beyond
    the figure's edge in its face colour), and write it atomically. The figure is drawn
    once and its pixels cut: savefig's ``bbox_inches="tight"``, used only where something
    is drawn beyond the figure's edge, draws it twice (a third of a report's plotting)."""
    fig.set_dpi(DPI)
    agg = FigureCanvasAgg(fig)
    agg.draw()
    drawn = fig.get_tightbbox(agg.get_renderer())
    width, height = agg.get_width_height()
    buf = io.BytesIO()
    if drawn.x0 < 0 or drawn.y0 < 0 or drawn.x1 * DPI > width or drawn.y1 * DPI > height:
        fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight", pad_inches=PAD_INCHES)
    else:
        box = drawn.padded(PAD_INCHES)
        x0, y0 = math.floor(box.x0 * DPI), math.floor(box.y0 * DPI)
        x1, y1 = math.ceil(box.x1 * DPI), math.ceil(box.y1 * DPI)
        face = np.array(fig.get_facecolor()) * 255
        canvas = np.pad(np.asarray(agg.buffer_rgba()), ((1, 1), (1, 1), (0, 0)))
        canvas[[0, -1], :], canvas[:, [0, -1]] = face, face  # a face-coloured border
        rows = np.clip(np.arange(height - y1, height - y0) + 1, 0, height + 1)
        cols = np.clip(np.arange(x0, x1) + 1, 0, width + 1)
        plt.imsave(buf, canvas[np.ix_(rows, cols)], format="png")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue(), force)


def precision_recall_plot(table: pd.DataFrame, path: Path, title: str, force: bool) -> None:
    """Precision against recall over the tau grid, each point labelled with log tau."""
    fig, ax = plt.subplots(figsize=(5, 4))
    ax.plot(table["recall"], table["precision"], "o-", ms=3)
    best = int(np.nanargmax(table["iou"].to_numpy())) if table["iou"].notna().any() else None
    if best is not None:
        row = table.iloc[best]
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


def _equal_3d(ax: Any, xyz: np.ndarray) -> None:
    """Equal scale on the three axes of a 3-D plot (a metre is as long on each), with
    room between the tick labels and the axis labels."""
    lo, hi = (xyz.min(axis=0), xyz.max(axis=0)) if len(xyz) else (np.zeros(3), np.ones(3))
    centre, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-3) * 1.05
    ax.set(xlim=(centre[0] - half, centre[0] + half), ylim=(centre[1] - half, centre[1] + half))
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(matplotlib.ticker.MaxNLocator(4))
        axis.labelpad = 10
    ax.tick_params(labelsize=7)


def trial_plot(steps: pd.DataFrame, trial: str, path: Path, force: bool = False) -> None:
    """The end-effector trajectory in 3-D, equal scale on every axis (paper Figs. 5, 7),
    and f, p_ref over the steps."""
    s = steps[steps["trial"] == trial].sort_values("step")
    fig = plt.figure(figsize=(11, 4.4))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot(s["x"], s["y"], s["z"], "r-", lw=2, label="end effector")
    ax.scatter(s["x"].iloc[:1], s["y"].iloc[:1], s["z"].iloc[:1], c="k", s=20, label="start")
    stop = s[s["stop"].astype(bool)]
    if len(stop):
        ax.scatter(stop["x"], stop["y"], stop["z"], c="b", marker="*", s=80, label="stop (N)")
    ax.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", title=f"{trial}: trajectory")
    _equal_3d(ax, s[["x", "y", "z"]].to_numpy())
    ax.legend(loc="upper left", fontsize=8)
    ax2 = fig.add_subplot(1, 2, 2)
    measured = "p_ref_measured" in s and s["p_ref_measured"].notna().any()  # p_ref filtered
    of = " (controller's, filtered)" if measured else ""
    ax2.plot(s["step"], s["f_ref"], "k-", label=f"f{of}")
    ax2.plot(s["step"], s["p_ref"], "r--", label=f"p_ref{of}")
    if measured:
        ax2.plot(s["step"], s["p_ref_measured"], "m:", label="p_ref measured (unfiltered)")
    ax2.set(xlabel="step k", ylabel="f, p_ref", title="objective at the reference camera")
    ax2.grid(alpha=0.3)
    ax2.legend()
    fig.subplots_adjust(left=0.02, right=0.97, wspace=0.3)
    save_figure(fig, path, force)


def overlay_plot(
    steps: pd.DataFrame, trials: pd.DataFrame, by: str, path: Path, force: bool = False
) -> None:
    """3DMTS trajectories relative to their start, coloured by condition (paper Fig. 8),
    equal scale on every axis; the legend in the conditions' order."""
    fig = plt.figure(figsize=(7.5, 5.5))
    ax = fig.add_subplot(projection="3d")
    values = sorted(trials[by].dropna().unique())
    cmap = plt.get_cmap("viridis", max(len(values), 1))
    drawn: dict[int, Any] = {}
    ends = [np.zeros((1, 3))]
    for _, t in trials[trials["method"] == "3dmts"].iterrows():
        s = steps[steps["trial"] == t["trial"]].sort_values("step")
        if s.empty or pd.isna(t[by]):
            continue
        k = values.index(t[by])
        xyz = s[["x", "y", "z"]].to_numpy() - s[["x", "y", "z"]].to_numpy()[0]
        (drawn[k],) = ax.plot(*xyz.T, color=cmap(k))
        ends.append(xyz)
    ax.set(xlabel="dx [m]", ylabel="dy [m]", zlabel="dz [m]", title=f"3DMTS trajectories by {by}")
    _equal_3d(ax, np.concatenate(ends))
    if drawn:
        order = sorted(drawn)
        labels = [f"{by} = {_fmt(values[k])}" for k in order]
        ax.legend(
            [drawn[k] for k in order],
            labels,
            fontsize=8,
            loc="center left",
            bbox_to_anchor=(1.08, 0.5),
        )
    fig.subplots_adjust(left=0.0, right=0.78)
    save_figure(fig, path, force)


def condition_plot(
    table: pd.DataFrame,
    errors: pd.DataFrame | None,
    by: str,
    path: Path,
    force: bool = False,
) -> None:
    """Per value of ``by``: mean dA of both methods and the paired 3DMTS - naive
    difference with its 95 % interval (the paper table); beside it, where the steps carry
    a true gradient, the median and 90th-percentile angle of 3DMTS's gradient to it."""
    panels = 2 if errors is not None and len(errors) else 1
    groups = _error_groups(errors, by) if errors is not None and panels == 2 else []
    height = 4 + 0.17 * (len(groups) + 3)  # room for the error panel's legend below it
    fig, axes = plt.subplots(1, panels, figsize=(5.5 * panels, height), squeeze=False)
    labels = [_fmt(v) for v in table[by]]
    x = range(len(labels))
    ax = axes[0][0]
    for dx, method in ((-0.2, "naive"), (0.2, "3dmts")):
        ax.bar([i + dx for i in x], table[f"{method}_delta_area_pct"], 0.4, label=method)
    mid, lo, hi = (table[f"paired_delta_area_pct{s}"] for s in ("", "_lo", "_hi"))
    ax.errorbar(
        list(x),
        mid,
        yerr=[mid - lo, hi - mid],
        fmt="ko",
        capsize=4,
        label="paired 3DMTS - naive (95 %)",
    )
    ax.set_xticks(list(x), labels, rotation=20, ha="right")
    ax.set(xlabel=by, ylabel="dA [percentage points]", title=f"mean dA by {by}")
    ax.axhline(0, color="0.6", lw=0.8)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.25), ncol=3)
    if panels == 2:
        assert errors is not None
        _error_panel(axes[0][1], errors, by, labels, groups)
    fig.tight_layout()
    save_figure(fig, path, force)


def _error_groups(errors: pd.DataFrame, by: str) -> list[tuple[str, pd.DataFrame]]:
    """The error panel's series: one per value of the other keys that vary on their own
    (e.g. sigma), named by them."""
    others = [
        k
        for k in ("sigma", "gradient_form", "array")
        if k in errors
        and k != by
        and errors[k].nunique() > 1
        and errors.groupby(by)[k].nunique().max() > 1  # not a mere alias of ``by``
    ]
    groups = errors.groupby(others, dropna=False) if others else [((), errors)]
    out = []
    for key, g in groups:
        values = list(key) if isinstance(key, tuple) else [key]
        out.append((", ".join(f"{k} {_fmt(v)}" for k, v in zip(others, values, strict=False)), g))
    return out


def _error_panel(
    ax: Any,
    errors: pd.DataFrame,
    by: str,
    labels: list[str],
    groups: list[tuple[str, pd.DataFrame]],
) -> None:
    """Median (solid) and 90th-percentile (dashed) angle to the true gradient over the
    views by ``by``, and the trials' median with its 95 % interval (diamonds, bars), one
    colour per group (``_error_groups``); the legend below the axes, one entry per colour
    and one per line style (inside, a dozen series hid the lines)."""
    for n, (name, g) in enumerate(groups):
        x = np.array([labels.index(_fmt(v)) for v in g[by]], dtype=float)
        ax.plot(x, g["angle_median_deg"], "o-", color=f"C{n}", label=name or "3DMTS")
        ax.plot(x, g["angle_p90_deg"], "s--", color=f"C{n}")
        mid = g["angle_trial_median_deg"].to_numpy()
        bars = [mid - g["angle_trial_lo_deg"].to_numpy(), g["angle_trial_hi_deg"].to_numpy() - mid]
        ax.errorbar(
            x + 0.08 * (n + 1), mid, np.nan_to_num(bars), fmt="D", ms=4, color=f"C{n}", capsize=2
        )
    ax.plot([], [], "k-", label="solid: median over the views")
    ax.plot([], [], "k--", label="dashed: 90th percentile")
    ax.plot([], [], "kD", ms=4, label="diamonds: the trials' median [95 % CI]")
    ax.plot(
        [labels.index(_fmt(v)) for v in errors[by]],
        errors["noise_floor_median_deg"],
        "k:",
        lw=0.8,
        label="truth's noise floor",
    )
    ax.set_xticks(range(len(labels)), labels, rotation=20, ha="right")
    ax.set_xlim(-0.5, len(labels) - 0.5)  # one condition too: its diamond beside its dot
    ax.set(xlabel=by, ylabel="angle to the true gradient [deg]", title="3DMTS gradient error")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.25), ncol=1)


def sweep_plot(
    summary: pd.DataFrame, swept: list[str], by: str, lower_is_better: bool, path: Path
) -> None:
    """The sweep's 3DMTS ``by`` over its swept parameters: a curve with the 95 % interval
    for one parameter; for several, one heatmap per pair, each cell the best value over
    the other parameters (annotated)."""
    col = f"3dmts_{by}"
    pairs = [(a, b) for i, a in enumerate(swept) for b in swept[i + 1 :]]
    panels = max(len(pairs), 1)
    fig, axes = plt.subplots(1, panels, figsize=(5.2 * panels, 4.2), squeeze=False)
    if len(swept) == 1:
        (k,) = swept
        s = summary.sort_values(k) if summary[k].dtype.kind in "if" else summary
        x = s[k] if s[k].dtype.kind in "if" else [_fmt(v) for v in s[k]]
        ax = axes[0][0]
        ax.plot(x, s[col], "o-", label=f"3DMTS {by}")
        ax.fill_between(x, s[f"{col}_lo"], s[f"{col}_hi"], alpha=0.25, label="95 % interval")
        ax.set(xlabel=k, ylabel=by, title=f"3DMTS {by} by {k}")
        ax.tick_params(axis="x", labelrotation=20)
        ax.legend(fontsize=8)
    for ax, (a, b) in zip(axes[0], pairs, strict=False):
        best = summary.groupby([a, b], dropna=False)[col]
        grid = (best.min() if lower_is_better else best.max()).unstack(b)
        im = ax.imshow(
            grid.to_numpy(dtype=float),
            aspect="auto",
            origin="lower",
            cmap="viridis_r" if lower_is_better else "viridis",
        )
        ax.set_xticks(range(grid.shape[1]), [_fmt(v) for v in grid.columns], rotation=30)
        ax.set_yticks(range(grid.shape[0]), [_fmt(v) for v in grid.index])
        values = grid.to_numpy(dtype=float)
        low, top = (np.nanmin(values), np.nanmax(values)) if np.isfinite(values).any() else (0, 1)
        for (i, j), v in np.ndenumerate(values):
            light = (v - low) / ((top - low) or 1.0) > 0.6  # viridis is light at its top
            light = not light if lower_is_better else light
            text = "-" if np.isnan(v) else f"{v:.3g}"
            ax.text(j, i, text, ha="center", va="center", fontsize=7, color="k" if light else "w")
        ax.set(xlabel=b, ylabel=a, title=f"{'min' if lower_is_better else 'max'} 3DMTS {by}")
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.tight_layout()
    save_figure(fig, path)


def tune_plot(
    study: pd.DataFrame, searched: list[str], by: str, lower_is_better: bool, path: Path
) -> None:
    """A tune's 3DMTS ``by`` per Optuna trial with the best so far, and one panel per
    searched parameter: the value against the parameter (pruned trials left out)."""
    done = study[study["state"] == "COMPLETE"]
    panels = 1 + len(searched)
    fig, axes = plt.subplots(1, panels, figsize=(4.4 * panels, 3.8), squeeze=False)
    ax = axes[0][0]
    best = done["value"].cummin() if lower_is_better else done["value"].cummax()
    ax.plot(done["number"], done["value"], "o", ms=3, alpha=0.6, label="trial")
    ax.step(done["number"], best, where="post", color="C3", label="best so far")
    ax.set(xlabel="Optuna trial", ylabel=by, title=f"3DMTS {by} per trial")
    ax.legend(fontsize=8)
    for ax, k in zip(axes[0][1:], searched, strict=True):
        x = done[k] if done[k].dtype.kind in "if" else [_fmt(v) for v in done[k]]
        ax.scatter(x, done["value"], c=done["number"], cmap="viridis", s=12)
        ax.set(xlabel=k, ylabel=by, title=f"{by} against {k}")
        ax.tick_params(axis="x", labelrotation=20)
    fig.tight_layout()
    save_figure(fig, path)
