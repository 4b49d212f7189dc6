"""The paper's tables: rows = condition value, columns = method x {mean f_N, delta-A %},
the best method per row marked. Censored trials are excluded from the means and counted."""

from __future__ import annotations

import html
import math

import pandas as pd

from mts_eval.errors import MtsError

METHOD_NAMES = {"naive": "Naive", "3dmts": "3DMTS"}
BY = {"theta": "theta", "w": "w", "r": "r", "sigma": "sigma"}


def paper_table(trials: pd.DataFrame, by: str) -> pd.DataFrame:
    """One row per value of ``by``: n, censored, mean f_N and mean delta-A per method."""
    if by not in trials.columns:
        raise MtsError(f"trials have no condition {by!r}; columns: {', '.join(trials.columns)}")
    rows = []
    for value, grp in trials.groupby(by, sort=True):
        row: dict[str, object] = {by: value}
        for method in ("naive", "3dmts"):
            g = grp[grp["method"] == method]
            used = g[~g["censored"].astype(bool)]
            row[f"{method}_n"] = len(used)
            row[f"{method}_censored"] = int(g["censored"].astype(bool).sum())
            row[f"{method}_f_N"] = used["f_N"].mean() if len(used) else math.nan
            row[f"{method}_delta_area_pct"] = (
                used["delta_area_pct"].mean() if len(used) else math.nan
            )
        rows.append(row)
    return pd.DataFrame(rows)


def _best(row: pd.Series, metric: str) -> str | None:
    vals = {m: row[f"{m}_{metric}"] for m in ("naive", "3dmts")}
    vals = {m: v for m, v in vals.items() if not pd.isna(v)}
    return max(vals, key=vals.get) if len(vals) == 2 else None  # type: ignore[arg-type]


def _cells(table: pd.DataFrame, by: str, mark: tuple[str, str]) -> list[list[str]]:
    out = []
    for _, row in table.iterrows():
        cells = [f"{row[by]:g}" if isinstance(row[by], float) else str(row[by])]
        for method in ("naive", "3dmts"):
            for metric, fmt in (("f_N", "{:.3f}"), ("delta_area_pct", "{:.1f}")):
                v = row[f"{method}_{metric}"]
                text = "-" if pd.isna(v) else fmt.format(v)
                if _best(row, metric) == method:
                    text = f"{mark[0]}{text}{mark[1]}"
                cells.append(text)
        cells.append(
            " / ".join(
                f"{int(row[f'{m}_n'])}"
                + (f" (+{int(row[f'{m}_censored'])} censored)" if row[f"{m}_censored"] else "")
                for m in ("naive", "3dmts")
            )
        )
        out.append(cells)
    return out


HEADER = ["f_N naive", "dA % naive", "f_N 3DMTS", "dA % 3DMTS", "trials naive / 3DMTS"]


def to_markdown(table: pd.DataFrame, by: str) -> str:
    head = [by, *HEADER]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(c) + " |" for c in _cells(table, by, ("**", "**"))]
    return "\n".join(lines) + "\n"


def to_latex(table: pd.DataFrame, by: str) -> str:
    lines = [
        r"\begin{tabular}{c|cc|cc|c}",
        r"\hline",
        f"{by} & " + r"\multicolumn{2}{c|}{Naive} & \multicolumn{2}{c|}{3DMTS} & trials \\",
        r" & $\bar{f}_N$ & $\Delta A$ [\%] & $\bar{f}_N$ & $\Delta A$ [\%] & \\",
        r"\hline",
    ]
    for c in _cells(table, by, (r"\textbf{", "}")):
        lines.append(" & ".join(x.replace("%", r"\%") for x in c) + r" \\")
    lines += [r"\hline", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


def to_html(table: pd.DataFrame, by: str, title: str, extra: str = "") -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in [by, *HEADER])
    body = "".join(
        "<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>"
        for row in _cells(table, by, ("<b>", "</b>"))
    )
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
        "</title><style>table{border-collapse:collapse}td,th{border:1px solid #999;"
        "padding:4px 8px;text-align:center}</style></head><body>"
        f"<h1>{html.escape(title)}</h1><table><tr>{head}</tr>{body}</table>{extra}"
        "</body></html>\n"
    )
