"""The paper's result tables (Hasan et al., Tables I–III) from evaluation results, in four formats.

Layout as in the paper: one row per prediction horizon (1–5 s), columns grouped by subset (or, in
Table I, by model with w/ and w/o maneuver recognition). Values are RMSE in metres; the best (lowest)
value of each row within each column group is bold. A missing value (a subset with no samples, a model
not run) is printed as "—" (never 0), and an empty subset's header says "n = 0".

``results`` everywhere is {variant name: the JSON object of ``evaluate_model``}.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from typing import Any

DISPLAY = {"slstm": "S-LSTM", "csp": "CSP", "sgan": "S-GAN", "polar": "Polar", "polar_vr": "Polar-Vr",
           "vlstm": "V-LSTM", "cv": "CV"}
LATEX_DISPLAY = {"Polar-Vr": r"Polar-\(V_r\)"}
FIVE = ("slstm", "csp", "sgan", "polar", "polar_vr")  # the paper's five methods (with maneuver recognition)
BASELINES = ("vlstm", "cv")  # beyond the paper, appended to Tables II and III when present
HORIZON_ROWS = (1, 2, 3, 4, 5)
DASH = "—"


@dataclass
class Group:
    label: str  # e.g. "overall", "merge", "S-LSTM"
    columns: list[str]  # column labels, e.g. ["S-LSTM", "CSP", …] or ["w/", "w/o"]
    values: list[list[float | None]]  # [column][horizon row] RMSE in m, None = missing
    n: int | None = None  # samples in the subset (None when the group is not a subset)

    def best(self, row: int) -> set[int]:
        """Columns holding the lowest value of ``row`` (ties all bold; none when all are missing)."""
        vals = [(c, v[row]) for c, v in enumerate(self.values) if v[row] is not None and math.isfinite(v[row])]
        if len(vals) < 2:
            return set()
        low = min(round(v, 2) for _, v in vals)
        return {c for c, v in vals if round(v, 2) == low}

    @property
    def header(self) -> str:
        return self.label if self.n is None else f"{self.label} (n = {self.n})"


@dataclass
class Table:
    name: str  # "table1"
    title: str  # "Table I"
    caption: str
    groups: list[Group] = field(default_factory=list)
    row_label: str = "Prediction horizon (s)"


def _rmse(result: dict[str, Any] | None, subset: str) -> list[float | None]:
    if not result:
        return [None] * len(HORIZON_ROWS)
    sub = result["subsets"].get(subset) or {}
    vals = sub.get("rmse") or [None] * len(HORIZON_ROWS)
    return [None if v is None or not math.isfinite(v) else float(v) for v in vals]


def _n(results: dict[str, dict[str, Any]], subset: str) -> int | None:
    for r in results.values():
        if r and subset in r.get("subsets", {}):
            return int(r["subsets"][subset]["n"])
    return None


def table1(results: dict[str, dict[str, Any]]) -> Table:
    """S-LSTM, CSP, S-GAN with (w/) and without (w/o) maneuver recognition, overall RMSE."""
    t = Table("table1", "Table I", "Overall RMSE (m) of the baselines with (w/) and without (w/o) the "
              "maneuver recognition module.")
    for name in ("slstm", "csp", "sgan"):
        t.groups.append(Group(DISPLAY[name], ["w/", "w/o"],
                              [_rmse(results.get(name), "overall"),
                               _rmse(results.get(f"{name}_nomaneuver"), "overall")]))
    return t


def _method_columns(results: dict[str, dict[str, Any]]) -> list[str]:
    return list(FIVE) + [b for b in BASELINES if b in results]


def _subset_table(name: str, title: str, caption: str, subsets: tuple[str, ...],
                  results: dict[str, dict[str, Any]]) -> Table:
    t = Table(name, title, caption)
    cols = _method_columns(results)
    for subset in subsets:
        t.groups.append(Group(subset, [DISPLAY[c] for c in cols], [_rmse(results.get(c), subset) for c in cols],
                              n=_n(results, subset)))
    return t


def table2(results: dict[str, dict[str, Any]]) -> Table:
    return _subset_table("table2", "Table II", "RMSE (m) of the five pooling methods (with maneuver recognition): "
                         "overall and keep.", ("overall", "keep"), results)


def table3(results: dict[str, dict[str, Any]]) -> Table:
    return _subset_table("table3", "Table III", "RMSE (m) on the merge, left and right maneuvers.",
                         ("merge", "left", "right"), results)


def paper_tables(results: dict[str, dict[str, Any]]) -> list[Table]:
    return [table1(results), table2(results), table3(results)]


# --- formats ------------------------------------------------------------------------------------------

def _fmt(v: float | None) -> str:
    return DASH if v is None else f"{v:.2f}"


def to_markdown(t: Table) -> str:
    head = [t.row_label] + [f"{g.header}: {c}" for g in t.groups for c in g.columns]
    lines = [f"**{t.title}.** {t.caption}", "", "| " + " | ".join(head) + " |",
             "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|"]
    for r, h in enumerate(HORIZON_ROWS):
        cells = [str(h)]
        for g in t.groups:
            best = g.best(r)
            cells += [f"**{_fmt(v[r])}**" if c in best else _fmt(v[r]) for c, v in enumerate(g.values)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def to_latex(t: Table) -> str:
    spec = "|c|" + "|".join(" ".join("c" for _ in g.columns) for g in t.groups) + "|"
    esc = lambda s: LATEX_DISPLAY.get(s, s.replace("_", r"\_"))  # noqa: E731
    groups = " & ".join(rf"\multicolumn{{{len(g.columns)}}}{{c|}}{{{esc(g.header)}}}" for g in t.groups)
    cols = " & ".join(esc(c) for g in t.groups for c in g.columns)
    lines = [r"\begin{table*}[t]", rf"\caption{{{t.caption}}}", r"\centering", r"\resizebox{\textwidth}{!}{",
             rf"\begin{{tabular}}{{{spec}}}", r"\hline",
             rf"Prediction horizon (s) & {groups}\\", rf" & {cols}\\", r"\hline\hline"]
    for r, h in enumerate(HORIZON_ROWS):
        cells = [str(h)]
        for g in t.groups:
            best = g.best(r)
            cells += [rf"\textbf{{{_fmt(v[r])}}}" if c in best else ("--" if v[r] is None else _fmt(v[r]))
                      for c, v in enumerate(g.values)]
        lines.append(" & ".join(cells) + r" \\")
    lines += [r"\hline", r"\end{tabular}}", rf"\label{{{t.name}}}", r"\end{table*}"]
    return "\n".join(lines) + "\n"


def to_rows(t: Table) -> list[dict[str, Any]]:
    """Long form: one record per (group, column, horizon)."""
    out = []
    for g in t.groups:
        for c, col in enumerate(g.columns):
            best = [c in g.best(r) for r in range(len(HORIZON_ROWS))]
            for r, h in enumerate(HORIZON_ROWS):
                out.append({"table": t.title, "group": g.label, "n": g.n, "column": col, "horizon_s": h,
                            "rmse_m": g.values[c][r], "best": best[r]})
    return out


def to_csv(t: Table) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=["table", "group", "n", "column", "horizon_s", "rmse_m", "best"],
                       lineterminator="\n")
    w.writeheader()
    for row in to_rows(t):
        w.writerow({k: ("" if v is None else (f"{v:.4f}" if isinstance(v, float) else v)) for k, v in row.items()})
    return buf.getvalue()


def to_json(t: Table) -> dict[str, Any]:
    return {"name": t.name, "title": t.title, "caption": t.caption, "row_label": t.row_label,
            "horizons_s": list(HORIZON_ROWS),
            "groups": [{"label": g.label, "n": g.n, "columns": g.columns, "rmse_m": g.values,
                        "best": [sorted(g.best(r)) for r in range(len(HORIZON_ROWS))]} for g in t.groups]}


def write_tables(tables: list[Table], out_dir) -> list[str]:
    """``<name>.md/.csv/.json/.tex`` per table plus ``tables.md`` with all of them; returns file names."""
    from pathlib import Path

    from trajpool.io import write_json_atomic, write_text_atomic

    out_dir = Path(out_dir)
    written = []
    for t in tables:
        write_text_atomic(out_dir / f"{t.name}.md", to_markdown(t))
        write_text_atomic(out_dir / f"{t.name}.csv", to_csv(t))
        write_json_atomic(out_dir / f"{t.name}.json", to_json(t))
        write_text_atomic(out_dir / f"{t.name}.tex", to_latex(t))
        written += [f"{t.name}.{ext}" for ext in ("md", "csv", "json", "tex")]
    json.dumps([to_json(t) for t in tables], allow_nan=False)  # strict JSON check
    return written
