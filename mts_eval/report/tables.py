"""The paper's tables: rows = condition value, columns = method x {mean f_N, delta-A %},
the best method per row marked, and the mean paired difference (3DMTS - naive on the same
scenes) with its 95 % Student-t interval. Censored trials are excluded from the means and
counted; a pair is dropped when either side is censored, a scene run by one method only
is counted as unpaired, and a method's repeated trials of one scene are averaged (counted
as repeated)."""

from __future__ import annotations

import html
import math
from typing import Any

import numpy as np
import pandas as pd

from mts_eval.errors import MtsError
from mts_eval.importers.build import CLOCK_TOLERANCE_S, MIXABLE_SHARE, UNVERIFIED
from mts_eval.report.outputs import rrd_name
from mts_eval.report.stats import counts_text, mean_ci, median_ci, method_means, pairs

METHOD_NAMES = {"naive": "Naive", "3dmts": "3DMTS"}
BY = {"theta": "theta", "w": "w", "r": "r", "sigma": "sigma"}


# trials.csv counts a replay must name per trial, and what they count
COUNT_WARNINGS = {
    "dropped_captures": "capture(s) dropped by the synchroniser (a camera had no image for them)",
    "far_samples": "capture(s) took their pose or joints from a sample further than the "
    "rig's sync tolerance (outside the recorded span, or across a hole in it)",
    "uniform_images": "camera image(s) of one colour throughout scored p = 0 (a dead or "
    "covered camera?)",
    "unlogged_steps": "step(s) without the controller's logged values where others have "
    'them: captures while the arm moved? (steps = "logged" in the rig profile)',
    "unreachable_steps": "step(s) with a camera pose the arm cannot reach, where m = 0 was "
    "assumed for it (w2 > 0)",
    "unstamped_messages": "message(s) without a header stamp, placed at their receive time",
    "extra_logged": "logged message(s) beside another for the same capture, not used (the one "
    "nearest the capture is)",
    "logged_late_steps": "step(s) whose logged values came later than the rig's sync tolerance "
    "after the capture: stamped after the move? They may be of the view before",
    "static_changes": "static transform(s) of the pose chain published again with another "
    "value: each capture took the value recorded last before it (from another parent frame, "
    "the last)",
    "repeated_stamps": "tf (pose chain) or joint-state sample(s) at a time already held, with "
    "another value: ignored, the first kept (as tf2 does)",
    "mixed_source_cameras": "camera(s) read from another kind of topic than the others of "
    "their trial (raw beside compressed): compression shifts p, which biases the gradient",
    "unverified_chunks": UNVERIFIED,
}

# trials.csv measurements a replay must name per trial where their size exceeds a limit:
# (limit, what it means, with the value's format)
LIMIT_WARNINGS = {
    "clock_offset_s": (
        CLOCK_TOLERANCE_S,
        "the cameras' stamps are {:+.3g} s off the pose's or joints' clock: its poses and "
        "joints are of another time than its images",
    ),
    "sync_tolerance_share": (
        MIXABLE_SHARE,
        "the rig's sync tolerance is {:.2g} of the cameras' frame period: images of two "
        "cameras that missed neighbouring captures can pair",
    ),
}

# trials.csv columns that are results or bookkeeping, not conditions to group by
NOT_CONDITIONS = {"trial", "method", "steps", "p_0", "p_N", "delta_area_pct", "f_N", "m_N"}
NOT_CONDITIONS |= {"stop_reason", "censored", "notes", "source", "assumed", "offset_error_mm"}
NOT_CONDITIONS |= {"fk_error_mm"}
NOT_CONDITIONS |= {"recorded_steps", "area_ratio", "path_length", "angle_to_true_deg"}
NOT_CONDITIONS |= {"p_source", "eps_above_gradient", "f_w1", "f_w2", "angle_to_full_deg"}
NOT_CONDITIONS |= {"est_angle_to_full_deg", "est_angle_to_true_deg"}
NOT_CONDITIONS |= set(COUNT_WARNINGS) | set(LIMIT_WARNINGS)


def condition_values(values: pd.Series) -> pd.Series:
    """A condition's values as one type: numbers where every value is a number or the
    text of one (a manifest's ``r = "0.06"`` beside a recording's 0.06), else text. Mixed,
    0.06 and "0.06" were two rows of a table that both read 0.06 (45 and "45" failed to
    sort), where a report read back from trials.csv, whose column pandas parses, had one."""
    numbers = pd.to_numeric(values.dropna(), errors="coerce")
    if numbers.notna().all():
        return pd.to_numeric(values)
    return values.where(values.isna(), values.astype(str))


def paper_table(trials: pd.DataFrame, by: str) -> pd.DataFrame:
    """One row per value of ``by``: n, censored, mean f_N and mean delta-A per method."""
    if by not in trials.columns:
        raise MtsError(
            f"grouping by {by!r}: the trials record no such condition; they have: "
            f"{', '.join(c for c in trials.columns if c not in NOT_CONDITIONS)}"
        )
    rows = []
    for value, grp in trials.groupby(by, sort=True, dropna=False):
        row: dict[str, object] = {by: value}
        for method, means in method_means(grp, ("naive", "3dmts")).items():
            for key in ("n", "censored", "f_N", "delta_area_pct"):
                row[f"{method}_{key}"] = means[key]
        for metric in ("f_N", "delta_area_pct"):  # the pair counts are dA's
            paired = pairs(grp, metric)
            mean, lo, hi = mean_ci(paired.diffs.to_numpy())
            row.update(
                {f"paired_{metric}": mean, f"paired_{metric}_lo": lo, f"paired_{metric}_hi": hi}
            )
        row["pairs"], row["dropped_pairs"] = len(paired.diffs), paired.dropped
        row["unpaired"], row["repeated_pairs"] = paired.unpaired, paired.repeated
        rows.append(row)
    return pd.DataFrame(rows)


SINGLE_VIEW_COLUMNS = {
    "single_view_n": "single-view n (censored)",
    "single_view_delta_area_pct": "dA % single-view",
    "3dmts_delta_area_pct": "dA % 3DMTS",
    "vs_3dmts": "paired single-view - 3DMTS [95 % CI] (pairs)",
    "vs_naive": "paired single-view - naive [95 % CI] (pairs)",
}


def _paired_text(grp: pd.DataFrame, a: str, b: str) -> str:
    paired = pairs(grp, "delta_area_pct", a, b)
    mean, lo, hi = mean_ci(paired.diffs.to_numpy())
    if not len(paired.diffs):
        return "-"
    interval = "no interval" if math.isnan(lo) else f"[{lo:+.1f}, {hi:+.1f}]"
    return f"{mean:+.1f} {interval} {paired.text()}"


def single_view_table(trials: pd.DataFrame, by: str) -> pd.DataFrame | None:
    """Per value of ``by``, where single-view trials were run: their n and mean dA beside
    3DMTS's, and the paired dA differences single-view - 3DMTS and single-view - naive on
    the same scenes (censored excluded). None without single-view trials."""
    if "single-view" not in set(trials["method"]):
        return None
    rows = []
    for value, grp in trials.groupby(by, sort=True, dropna=False):
        sv = grp[grp["method"] == "single-view"]
        used = sv[~sv["censored"].astype(bool)]
        mts = grp[(grp["method"] == "3dmts") & ~grp["censored"].astype(bool)]
        rows.append(
            {
                by: value,
                "single_view_n": f"{len(used)} ({len(sv) - len(used)})",
                "single_view_delta_area_pct": used["delta_area_pct"].mean(),
                "3dmts_delta_area_pct": mts["delta_area_pct"].mean(),
                "vs_3dmts": _paired_text(grp, "single-view", "3dmts"),
                "vs_naive": _paired_text(grp, "single-view", "naive"),
            }
        )
    return pd.DataFrame(rows)


def method_details(trials: pd.DataFrame, by: str) -> pd.DataFrame:
    """Per value of ``by`` and method: trials, mean p_N, steps and path length (censored
    excluded), and how many trials ended by each stop reason (censored included)."""
    rows = []
    for (value, method), g in trials.groupby([by, "method"], sort=True, dropna=False):
        used = g[~g["censored"].astype(bool)]
        reasons = g["stop_reason"].value_counts().sort_index()
        rows.append(
            {
                by: value,
                "method": method,
                "n": len(used),
                "p_N": used["p_N"].mean(),
                "steps": used["steps"].mean(),
                "path_length_m": used["path_length"].mean(),
                "stop_reasons": ", ".join(f"{k} {v}" for k, v in reasons.items()),
            }
        )
    return pd.DataFrame(rows)


def _best(row: pd.Series, metric: str, fmt: str) -> str | None:
    """The method with the higher ``metric``; None when either is missing or both read
    the same as printed (a tie is not marked)."""
    vals = {m: row[f"{m}_{metric}"] for m in ("naive", "3dmts")}
    vals = {m: v for m, v in vals.items() if not pd.isna(v)}
    if len(vals) < 2 or len({fmt.format(v) for v in vals.values()}) == 1:
        return None
    return max(vals, key=vals.get)  # type: ignore[arg-type]


def _cells(table: pd.DataFrame, by: str, mark: tuple[str, str]) -> list[list[str]]:
    out = []
    for _, row in table.iterrows():
        key = row[by]
        cells = [
            "(not recorded)" if pd.isna(key) else f"{key:g}" if isinstance(key, float) else str(key)
        ]
        for method in ("naive", "3dmts"):
            for metric, fmt in (("f_N", "{:.3f}"), ("delta_area_pct", "{:.1f}")):
                v = row[f"{method}_{metric}"]
                text = "-" if pd.isna(v) else fmt.format(v)
                if _best(row, metric, fmt) == method:
                    text = f"{mark[0]}{text}{mark[1]}"
                cells.append(text)
        d, lo, hi = (row[f"paired_delta_area_pct{s}"] for s in ("", "_lo", "_hi"))
        interval = "(one pair: no interval)" if pd.isna(lo) else f"[{lo:+.1f}, {hi:+.1f}]"
        cells.append("-" if pd.isna(d) else f"{d:+.1f} {interval}")
        cells.append(
            " / ".join(
                f"{int(row[f'{m}_n'])}"
                + (f" (+{int(row[f'{m}_censored'])} censored)" if row[f"{m}_censored"] else "")
                for m in ("naive", "3dmts")
            )
        )
        counts = ("pairs", "dropped_pairs", "unpaired", "repeated_pairs")
        cells.append(counts_text(*(int(row[k]) for k in counts)))
        out.append(cells)
    return out


HEADER = [
    "f_N naive",
    "dA % naive",
    "f_N 3DMTS",
    "dA % 3DMTS",
    "paired dA 3DMTS - naive [95 % CI]",
    "trials naive / 3DMTS",
    "pairs",
]


def to_markdown(table: pd.DataFrame, by: str) -> str:
    head = [by, *HEADER]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    cells = _cells(table, by, ("**", "**"))
    lines += ["| " + " | ".join([key.replace("|", r"\|"), *c]) + " |" for key, *c in cells]
    return "\n".join(lines) + "\n"


TEX_SPECIAL = {c: "\\" + c for c in "&%$#_{}"}
TEX_SPECIAL |= {"~": r"\~{}", "^": r"\^{}", "\\": r"\textbackslash{}"}


def tex(text: str) -> str:
    r"""``text`` with LaTeX's special characters escaped (a condition's name or value).

    >>> print(tex("leaf_density 5%"))
    leaf\_density 5\%
    """
    return "".join(TEX_SPECIAL.get(c, c) for c in text)


def to_latex(table: pd.DataFrame, by: str) -> str:
    lines = [
        r"\begin{tabular}{c|cc|cc|c|c|c}",
        r"\hline",
        f"{tex(by)} & "
        + r"\multicolumn{2}{c|}{Naive} & \multicolumn{2}{c|}{3DMTS} & paired & trials & pairs \\",
        r" & $\bar{f}_N$ & $\Delta A$ [\%] & $\bar{f}_N$ & $\Delta A$ [\%] & "
        r"$\Delta A_{3DMTS} - \Delta A_{naive}$ [95\% CI] & & \\",
        r"\hline",
    ]
    for key, *c in _cells(table, by, (r"\textbf{", "}")):
        lines.append(" & ".join([tex(key), *(x.replace("%", r"\%") for x in c)]) + r" \\")
    lines += [r"\hline", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


STYLE = (
    "body{font-family:sans-serif;max-width:1250px;margin:1em auto;padding:0 1em}"
    "table{border-collapse:collapse}td,th{border:1px solid #999;padding:4px 8px;"
    "text-align:center}figure{margin:1em 0}figcaption{font-size:90%;color:#333}"
    ".thumbs{display:flex;flex-wrap:wrap;gap:8px}.thumbs figure{margin:0;width:232px}"
    ".thumbs img{width:112px;margin-right:4px}.meta td{text-align:left}"
    ".meta{font-size:85%}"
)


def to_html(table: pd.DataFrame, by: str, title: str, extra: str = "", header: str = "") -> str:
    """The report page: ``header`` (how it was made), the paper table, then ``extra``."""
    head = "".join(f"<th>{html.escape(h)}</th>" for h in [by, *HEADER])
    body = "".join(
        "<tr>" + "".join(f"<td>{c}</td>" for c in [html.escape(key), *row]) + "</tr>"
        for key, *row in _cells(table, by, ("<b>", "</b>"))
    )
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
        f"</title><style>{STYLE}</style></head><body>"
        f"<h1>{html.escape(title)}</h1>{header}<table><tr>{head}</tr>{body}</table>{extra}"
        "</body></html>\n"
    )


def made_by(meta: dict[str, Any]) -> str:
    """One line under a table: the command and the code that made it (from its run.json)."""
    return (
        f"Made by `{' '.join(meta['command'])}` (mts-eval files SHA-256 `{meta['code']}`); "
        "settings, versions and input hashes in run.json."
    )


def header_html(meta: dict[str, Any]) -> str:
    """How a report was made, from its run.json: the command, the settings that are set,
    the inputs and the versions."""
    command = " ".join(meta["command"])
    settings = ", ".join(
        f"{k}={v}" for k, v in meta["parameters"].items() if v is not None and v != ""
    )
    versions = ", ".join(f"{k} {v}" for k, v in meta["versions"].items() if v)
    rows = (
        ("command", command),
        ("settings", settings),
        ("inputs", f"{len(meta['inputs'])} (paths, sizes and sha256 in run.json)"),
        ("versions", f"{versions}; Python {meta['python']}"),
        ("code", f"SHA-256 of mts-eval's files {meta['code']}"),
    )
    cells = "".join(f"<tr><th>{k}</th><td><code>{html.escape(v)}</code></td></tr>" for k, v in rows)
    return f"<table class='meta'>{cells}</table><p></p>"


ERROR_COLUMNS = {
    "n_steps": "steps",
    "n_trials": "trials",
    "angle_median_deg": "views' median angle [deg]",
    "angle_trial_median": "trials' median angle [95 % CI] [deg]",
    "angle_p90_deg": "views' p90 angle [deg]",
    "length_ratio_median": "median length ratio",
    "noise_floor_median_deg": "median noise floor [deg]",
    "est_angle_median_deg": "estimator's median angle [deg]",
    "est_angle_p90_deg": "estimator's p90 angle [deg]",
    "est_angle_trial_median": "estimator's trials' median angle [95 % CI] [deg]",
}


def gradient_error_table(
    steps: pd.DataFrame, trials: pd.DataFrame, by: str, setting: dict[str, str]
) -> pd.DataFrame | None:
    """The array's gradient against the true one (3DMTS steps that carry it), per value
    of ``by``, of sigma, of the gradient form and of the array: median and 90th-percentile
    angle, median length ratio and the truth's own noise floor; and the median over
    trials of each trial's median angle with its distribution-free 95 % interval
    (``median_ci``: the steps of one trial follow each other and are not independent, so
    the interval is over trials); the same for a single-view estimator's angle where the
    steps carry one. ``setting`` (e.g. the segmenter) labels every row. None when no step
    carries a true gradient."""
    if "angle_to_true_deg" not in steps.columns:
        return None
    keys = [by] + [
        k for k in ("sigma", "gradient_form", "array") if k in trials.columns and k != by
    ]
    cond = trials[["trial", *keys]].drop_duplicates("trial")
    rows = steps[(steps["method"] == "3dmts") & steps["angle_to_true_deg"].notna()]
    rows = rows.merge(cond, on="trial", how="left")
    if rows.empty:
        return None
    out = rows.groupby(keys, sort=True, dropna=False).agg(
        n_steps=("angle_to_true_deg", "size"),
        angle_median_deg=("angle_to_true_deg", "median"),
        angle_p90_deg=("angle_to_true_deg", lambda a: float(np.percentile(a, 90))),
        length_ratio_median=("length_ratio_true", "median"),
        noise_floor_median_deg=("true_noise_floor_deg", "median"),
        **(
            {
                "est_angle_median_deg": ("est_angle_to_true_deg", "median"),
                "est_angle_p90_deg": ("est_angle_to_true_deg", _p90),
            }
            if "est_angle_to_true_deg" in rows.columns
            else {}
        ),
    )
    out = out.reset_index()
    out = out.merge(_trial_medians(rows, keys, "angle_to_true_deg", "angle"), on=keys, how="left")
    if "est_angle_to_true_deg" in rows.columns:
        est = _trial_medians(rows, keys, "est_angle_to_true_deg", "est_angle")
        out = out.merge(est.rename(columns={"n_trials": "est_n_trials"}), on=keys, how="left")
    first = [*keys, "n_steps", "n_trials", "angle_median_deg", "angle_p90_deg"]
    first += ["angle_trial_median_deg", "angle_trial_lo_deg", "angle_trial_hi_deg"]
    out = out[first + [c for c in out.columns if c not in first]]
    for k, v in setting.items():
        out[k] = v
    return out


def _trial_medians(rows: pd.DataFrame, keys: list[str], column: str, name: str) -> pd.DataFrame:
    """Per group of ``keys``: its trials, the median of their median ``column`` (each
    trial's over its finite values), and that median's 95 % interval (NaN bounds below 6
    trials), as ``<name>_trial_median_deg``, ``_lo_deg`` and ``_hi_deg``."""
    finite = rows[np.isfinite(rows[column])]
    per_trial = finite.groupby([*keys, "trial"], dropna=False)[column].median()
    out = []
    for group, angles in per_trial.groupby(level=list(range(len(keys))), dropna=False):
        mid, lo, hi = median_ci(angles.to_numpy())
        values = group if isinstance(group, tuple) else (group,)
        out.append(
            {**dict(zip(keys, values, strict=True)), "n_trials": len(angles)}
            | {f"{name}_trial_median_deg": mid, f"{name}_trial_lo_deg": lo}
            | {f"{name}_trial_hi_deg": hi}
        )
    columns = [*keys, "n_trials"] + [f"{name}_trial_{k}_deg" for k in ("median", "lo", "hi")]
    return pd.DataFrame(out, columns=columns)


def error_display(errors: pd.DataFrame) -> pd.DataFrame:
    """The gradient-error table as shown: the trials' median angle and its interval in one
    column ("4.37 [3.1, 5.9]"; no interval below 6 trials), the array's and, where there
    is one, the estimator's, each after its 90th percentile."""
    shown = errors.copy()
    for name in ("angle", "est_angle"):
        if f"{name}_trial_median_deg" not in shown:
            continue
        cells = [
            f"{_fmt(m)} [{_fmt(lo)}, {_fmt(hi)}]"
            if np.isfinite(lo)
            else f"{_fmt(m)} (no interval: {n})"
            for m, lo, hi, n in zip(
                shown.pop(f"{name}_trial_median_deg"),
                shown.pop(f"{name}_trial_lo_deg"),
                shown.pop(f"{name}_trial_hi_deg"),
                shown["n_trials"] if name == "angle" else shown.pop("est_n_trials"),
                strict=True,
            )
        ]
        at = list(shown.columns).index(f"{name}_p90_deg") + 1
        shown.insert(at, f"{name}_trial_median", cells)
    return shown


def _p90(a: pd.Series) -> float:
    """The 90th percentile of the finite values (NaN when there are none)."""
    a = a[np.isfinite(a)]
    return float(np.percentile(a, 90)) if len(a) else math.nan


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return "-" if math.isnan(v) else f"{v:.3g}"
    return str(v)


def plain_markdown(table: pd.DataFrame, names: dict[str, str]) -> str:
    """A table as Markdown, columns renamed by ``names`` where given."""
    head = [names.get(c, c) for c in table.columns]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(_fmt(v) for v in row) + " |" for row in table.itertuples(False)]
    return "\n".join(lines) + "\n"


def plain_latex(table: pd.DataFrame, names: dict[str, str]) -> str:
    head = " & ".join(tex(names.get(c, c)) for c in table.columns)
    body = [" & ".join(tex(_fmt(v)) for v in row) + r" \\" for row in table.itertuples(False)]
    cols = "c" * len(table.columns)
    return (
        "\n".join(
            [
                rf"\begin{{tabular}}{{{cols}}}",
                r"\hline",
                head + r" \\",
                r"\hline",
                *body,
                r"\hline",
                r"\end{tabular}",
            ]
        )
        + "\n"
    )


TRIAL_COLUMNS = ["trial", "method", "steps", "p_0", "p_N", "delta_area_pct", "stop_reason"]


def trials_html(trials: pd.DataFrame, by: str, rrd_files: set[str]) -> str:
    """One row per trial (method, condition, steps, p_0, p_N, dA, stop reason), with a
    link to its .rrd where one was written (``rrd_files``: names under rrd/)."""
    cols = [c for c in [TRIAL_COLUMNS[0], TRIAL_COLUMNS[1], by, *TRIAL_COLUMNS[2:]] if c in trials]
    head = "".join(f"<th>{html.escape(c)}</th>" for c in [*cols, "censored", "rerun"])
    rows = []
    for t in trials.to_dict("records"):
        name = rrd_name(str(t["trial"]))
        link = (
            f"<a href='rrd/{html.escape(name)}'>{html.escape(name)}</a>"
            if name in rrd_files
            else "-"
        )
        cells = "".join(f"<td>{html.escape(_fmt(t[c]))}</td>" for c in cols)
        rows.append(f"<tr>{cells}<td>{'yes' if t['censored'] else ''}</td><td>{link}</td></tr>")
    return f"<h2>Trials</h2><table><tr>{head}</tr>{''.join(rows)}</table>"


def plain_html(table: pd.DataFrame, names: dict[str, str]) -> str:
    head = "".join(f"<th>{html.escape(names.get(c, c))}</th>" for c in table.columns)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(_fmt(v))}</td>" for v in row) + "</tr>"
        for row in table.itertuples(False)
    )
    return f"<table><tr>{head}</tr>{body}</table>"
