"""The paper's result tables (Hasan et al., Tables I–III) from evaluation results, in four formats.

Layout as in the paper: one row per prediction horizon (1–5 s), columns grouped by subset (or, in
Table I, by model with w/ and w/o maneuver recognition). Values are RMSE in metres, with the half-width
of the result's 95 % vehicle-bootstrap interval (``rmse_ci``) where present ("1.23 ± 0.05"; the CSV and
JSON carry the bounds) and the standard deviation over training seeds (``rmse_std``) where present.

Bold means *significantly* best: the lowest value of a row within its group is bold only where a paired
vehicle bootstrap of its difference with every other column of the group (``paired_difference_ci``, on
the same test samples, ``errors`` given) lies below zero. Ties, insignificant differences and tables
made without per-sample errors stay plain (the caption says which). A missing value (a subset with no
samples, a model not run) is printed as "—" (never 0), and an empty subset's header says "n = 0".

``results`` everywhere is {variant name: the JSON object of ``evaluate_model``}; ``errors`` is
{variant name: its ``SampleErrors``, or a list of them for several training seeds}.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from trajpool.evaluate.bootstrap import paired_difference_ci
from trajpool.formatting import DASH, fmt
from trajpool.io import write_json_atomic, write_text_atomic

DISPLAY = {"slstm": "S-LSTM", "csp": "CSP", "sgan": "S-GAN", "polar": "Polar", "polar_vr": "Polar-Vr",
           "vlstm": "V-LSTM", "cv": "CV", "cv_raw": "CV (2-point)", "cv_speed": "CV (speed at t)",
           "ca": "CA (Kalman)"}
LATEX_DISPLAY = {"Polar-Vr": r"Polar-\(V_r\)"}
FIVE = ("slstm", "csp", "sgan", "polar", "polar_vr")  # the paper's five methods (with maneuver recognition)
PHYSICS = ("cv", "cv_raw", "cv_speed", "ca")  # the physics baselines (models/zoo.py PHYSICS_BASELINES)
BASELINES = ("vlstm", *PHYSICS)  # beyond the paper, appended to Tables II and III when present
HORIZON_ROWS = (1, 2, 3, 4, 5)
MIN_VEHICLES = 30  # a class with fewer distinct vehicles is flagged in every table and never bold


@dataclass
class Group:
    label: str  # e.g. "overall", "merge", "S-LSTM"
    columns: list[str]  # column labels, e.g. ["S-LSTM", "CSP", …] or ["w/", "w/o"]
    values: list[list[float | None]]  # [column][horizon row] RMSE in m, None = missing
    n: int | None = None  # samples evaluated in the subset (None when the group is not a subset)
    subset: str = "overall"  # the subset every column of the group is read from
    ci: list[list[list[float] | None]] | None = None  # [column][row] [low, high] of rmse_ci, None = none
    std: list[list[float | None]] | None = None  # [column][row] rmse_std over seeds, None = none
    errors: list[Any] | None = None  # [column] SampleErrors (or a list of seeds) for the paired test
    n_split: int | None = None  # samples of the subset in the split (differs from n when stratified)
    vehicles: int | None = None  # distinct vehicles evaluated in the subset
    seeds: list[int | None] | None = None  # [column] training seeds its value is the mean of (None: not recorded)
    horizon: str = "deo"
    n_boot: int = 1000
    seed: int = 0
    _diffs: dict[tuple[int, int], np.ndarray] = field(default_factory=dict, repr=False)

    def best(self, row: int) -> set[int]:
        """The column whose value of ``row`` is lowest *and* significantly below every other present
        value (paired vehicle bootstrap of the difference excludes zero); empty otherwise."""
        vals = [(c, x) for c, v in enumerate(self.values) if (x := v[row]) is not None and math.isfinite(x)]
        if len(vals) < 2 or self.errors is None or self.small:
            return set()
        low = min(v for _, v in vals)
        winners = [c for c, v in vals if v == low]
        if len(winners) > 1:
            return set()  # an exact tie
        win = winners[0]
        for c, _ in vals:
            if c != win and not self.difference_ci(win, c)[row, 1] < 0:
                return set()
        return {win}

    def difference_ci(self, a: int, b: int) -> np.ndarray:
        """(5, 2) paired interval of RMSE(column a) − RMSE(column b); NaN without both columns' errors."""
        if (a, b) not in self._diffs:
            ea, eb = (self.errors or [None] * len(self.columns))[a], (self.errors or [None] * len(self.columns))[b]
            self._diffs[(a, b)] = (np.full((len(HORIZON_ROWS), 2), np.nan) if ea is None or eb is None else
                                   paired_difference_ci(ea, eb, self.subset, self.horizon, self.n_boot, self.seed))
        return self._diffs[(a, b)]

    def half_width(self, col: int, row: int) -> float | None:
        """Half the width of the column's interval at ``row`` (None when it has none)."""
        ci = self.ci[col][row] if self.ci else None
        return None if ci is None else (ci[1] - ci[0]) / 2

    def sd(self, col: int, row: int) -> float | None:
        return self.std[col][row] if self.std else None

    @property
    def small(self) -> bool:
        """Fewer than ``MIN_VEHICLES`` distinct vehicles: flagged, and never bold."""
        return self.vehicles is not None and self.vehicles < MIN_VEHICLES

    @property
    def header(self) -> str:
        if self.n is None:
            return self.label
        parts = [f"n = {self.n}" + (f" of {self.n_split}" if self.n_split not in (None, self.n) else "")]
        if self.vehicles is not None and self.n:
            parts.append(f"{self.vehicles} vehicle{'s' if self.vehicles != 1 else ''}")
        if self.small:
            parts.append(f"⚠ fewer than {MIN_VEHICLES} vehicles: never bold")
        return f"{self.label} ({', '.join(parts)})"


@dataclass
class Table:
    name: str  # "table1"
    title: str  # "Table I"
    caption: str
    groups: list[Group] = field(default_factory=list)
    row_label: str = "Prediction horizon (s)"


def _entry(result: dict[str, Any] | None, subset: str) -> dict[str, Any]:
    return ((result or {}).get("subsets") or {}).get(subset) or {}


def _rmse(result: dict[str, Any] | None, subset: str) -> list[float | None]:
    vals = _entry(result, subset).get("rmse") or [None] * len(HORIZON_ROWS)
    return [None if v is None or not math.isfinite(v) else float(v) for v in vals]


def _ci(result: dict[str, Any] | None, subset: str) -> list[list[float] | None]:
    vals = _entry(result, subset).get("rmse_ci") or [None] * len(HORIZON_ROWS)
    return [None if v is None else [float(v[0]), float(v[1])] for v in vals]


def _std(result: dict[str, Any] | None, subset: str) -> list[float | None]:
    vals = _entry(result, subset).get("rmse_std") or [None] * len(HORIZON_ROWS)
    return [None if v is None or not math.isfinite(v) else float(v) for v in vals]


def _subset_field(results: dict[str, dict[str, Any]], subset: str, key: str) -> int | None:
    """The subset's ``key`` (n, n_split, vehicles) from the first result that has it: the same samples
    were evaluated for every variant."""
    for r in results.values():
        entry = _entry(r, subset)
        if entry and entry.get(key) is not None:
            return int(entry[key])
    return None


def _n(results: dict[str, dict[str, Any]], subset: str) -> int | None:
    return _subset_field(results, subset, "n")


def _group(label: str, columns: list[str], variants: list[str], subset: str, results: dict[str, dict[str, Any]],
           errors: Mapping[str, Any] | None, is_subset: bool) -> Group:
    """A column group read from ``results`` (and ``errors`` for the significance test)."""
    picked = [results.get(v) for v in variants]
    horizons = {r.get("horizon", "deo") for r in picked if r}
    return Group(label, columns, [_rmse(r, subset) for r in picked],
                 n=_n(results, subset) if is_subset else None, subset=subset,
                 ci=[_ci(r, subset) for r in picked], std=[_std(r, subset) for r in picked],
                 errors=None if errors is None else [errors.get(v) for v in variants],
                 n_split=_subset_field(results, subset, "n_split") if is_subset else None,
                 vehicles=_subset_field(results, subset, "vehicles"),
                 seeds=[len(r["seeds"]) if r and isinstance(r.get("seeds"), list) else None for r in picked],
                 horizon=horizons.pop() if len(horizons) == 1 else "deo")


def _significance_note(t: "Table", errors: Mapping[str, Any] | None) -> None:
    """Say in the caption what ± and bold mean for this table."""
    has_ci = any(g.ci and any(c is not None for col in g.ci for c in col) for g in t.groups)
    has_sd = any(g.std and any(v is not None for col in g.std for v in col) for g in t.groups)
    counts = sorted({k for g in t.groups for k in (g.seeds or []) if k is not None})
    notes = []
    if counts:
        notes.append("Each trained model's value is the mean of " + " or ".join(map(str, counts))
                     + (" training seed" if counts == [1] else " training seeds")
                     + (" (one seed: no seed spread)" if 1 in counts else "")
                     + "; a physics baseline is deterministic.")
    if has_ci:
        notes.append("± is the half-width of the 95 % interval of a bootstrap over training seeds, then vehicles.")
    if has_sd:
        notes.append("sd: standard deviation over training seeds.")
    if errors is None:
        notes.append("Nothing is bold: no per-sample errors were given, so no difference was tested.")
    else:
        notes.append("Bold: lowest in its group and significantly below every other column of it (paired "
                     "two-level bootstrap of the difference on the same test samples, 95 %); ties stay plain, and "
                     f"so does a class of fewer than {MIN_VEHICLES} vehicles (⚠).")
    t.caption = " ".join([t.caption] + notes)


def table1(results: dict[str, dict[str, Any]], errors: Mapping[str, Any] | None = None) -> Table:
    """S-LSTM, CSP, S-GAN with (w/) and without (w/o) maneuver recognition, overall RMSE."""
    t = Table("table1", "Table I", "Overall RMSE (m) of the baselines with (w/) and without (w/o) the "
              "maneuver recognition module.")
    for name in ("slstm", "csp", "sgan"):
        t.groups.append(_group(DISPLAY[name], ["w/", "w/o"], [name, f"{name}_nomaneuver"], "overall", results,
                               errors, is_subset=False))
    _significance_note(t, errors)
    return t


def _method_columns(results: dict[str, dict[str, Any]]) -> list[str]:
    return list(FIVE) + [b for b in BASELINES if b in results]


def _subset_table(name: str, title: str, caption: str, subsets: tuple[str, ...],
                  results: dict[str, dict[str, Any]], errors: Mapping[str, Any] | None) -> Table:
    t = Table(name, title, caption)
    cols = _method_columns(results)
    for subset in subsets:
        t.groups.append(_group(subset, [DISPLAY[c] for c in cols], cols, subset, results, errors, is_subset=True))
    _significance_note(t, errors)
    return t


def table2(results: dict[str, dict[str, Any]], errors: Mapping[str, Any] | None = None) -> Table:
    return _subset_table("table2", "Table II", "RMSE (m) of the five pooling methods (with maneuver recognition): "
                         "overall and keep.", ("overall", "keep"), results, errors)


def table3(results: dict[str, dict[str, Any]], errors: Mapping[str, Any] | None = None) -> Table:
    return _subset_table("table3", "Table III", "RMSE (m) on the merge, left and right maneuvers.",
                         ("merge", "left", "right"), results, errors)


def paper_tables(results: dict[str, dict[str, Any]], errors: Mapping[str, Any] | None = None) -> list[Table]:
    """Tables I–III; ``errors`` {variant: SampleErrors or a list of seeds} enables the significance bold."""
    return [table1(results, errors), table2(results, errors), table3(results, errors)]


# --- formats ------------------------------------------------------------------------------------------

def _md_cell(g: Group, c: int, r: int, best: set[int]) -> str:
    """"**1.23** ± 0.05 (sd 0.02)": the value (bold when significantly best), ± half-width, seed sd."""
    v = g.values[c][r]
    if v is None:
        return DASH
    text = f"**{fmt(v)}**" if c in best else fmt(v)
    hw, sd = g.half_width(c, r), g.sd(c, r)
    if hw is not None:
        text += f" ± {hw:.2f}"
    if sd is not None:
        text += f" (sd {sd:.2f})"
    return text


def _tex_cell(g: Group, c: int, r: int, best: set[int]) -> str:
    v = g.values[c][r]
    if v is None:
        return "--"
    text = rf"\textbf{{{fmt(v)}}}" if c in best else fmt(v)
    hw = g.half_width(c, r)
    if hw is not None:
        text += rf"{{\scriptsize$\pm${hw:.2f}}}"
    return text


def to_markdown(t: Table) -> str:
    head = [t.row_label] + [f"{g.label}: {c}" for g in t.groups for c in g.columns]
    counts = "; ".join(g.header for g in t.groups if g.n is not None)  # once, not in every column's header
    lines = [f"**{t.title}.** {t.caption}", "", *([f"Samples: {counts}.", ""] if counts else []),
             "| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|"]
    for r, h in enumerate(HORIZON_ROWS):
        cells = [str(h)]
        for g in t.groups:
            best = g.best(r)
            cells += [_md_cell(g, c, r, best) for c in range(len(g.values))]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def to_latex(t: Table) -> str:
    spec = "|c|" + "|".join(" ".join("c" for _ in g.columns) for g in t.groups) + "|"
    esc = lambda s: LATEX_DISPLAY.get(s, s.replace("_", r"\_"))  # noqa: E731
    groups = " & ".join(rf"\multicolumn{{{len(g.columns)}}}{{c|}}{{{esc(g.header)}}}" for g in t.groups)
    cols = " & ".join(esc(c) for g in t.groups for c in g.columns)
    caption = t.caption.replace("%", r"\%").replace("±", r"$\pm$")
    lines = [r"\begin{table*}[t]", rf"\caption{{{caption}}}", r"\centering", r"\resizebox{\textwidth}{!}{",
             rf"\begin{{tabular}}{{{spec}}}", r"\hline",
             rf"Prediction horizon (s) & {groups}\\", rf" & {cols}\\", r"\hline\hline"]
    for r, h in enumerate(HORIZON_ROWS):
        cells = [str(h)]
        for g in t.groups:
            best = g.best(r)
            cells += [_tex_cell(g, c, r, best) for c in range(len(g.values))]
        lines.append(" & ".join(cells) + r" \\")
    lines += [r"\hline", r"\end{tabular}}", rf"\label{{{t.name}}}", r"\end{table*}"]
    return "\n".join(lines) + "\n"


def to_rows(t: Table) -> list[dict[str, Any]]:
    """Long form: one record per (group, column, horizon)."""
    out = []
    for g in t.groups:
        bests = [g.best(r) for r in range(len(HORIZON_ROWS))]
        for c, col in enumerate(g.columns):
            for r, h in enumerate(HORIZON_ROWS):
                ci = g.ci[c][r] if g.ci else None
                out.append({"table": t.title, "group": g.label, "n": g.n, "column": col, "horizon_s": h,
                            "rmse_m": g.values[c][r], "best": c in bests[r],
                            "rmse_low": None if ci is None else ci[0], "rmse_high": None if ci is None else ci[1],
                            "rmse_std": g.sd(c, r), "n_split": g.n_split, "vehicles": g.vehicles})
    return out


CSV_FIELDS = ["table", "group", "n", "column", "horizon_s", "rmse_m", "best", "rmse_low", "rmse_high", "rmse_std",
              "n_split", "vehicles"]


def to_csv(t: Table) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS, lineterminator="\n")
    w.writeheader()
    for row in to_rows(t):
        w.writerow({k: ("" if v is None else (f"{v:.4f}" if isinstance(v, float) else v)) for k, v in row.items()})
    return buf.getvalue()


def to_json(t: Table) -> dict[str, Any]:
    significance = (None if all(g.errors is None for g in t.groups) else
                    "paired vehicle bootstrap of the RMSE difference, 95 %, against every other column")
    return {"name": t.name, "title": t.title, "caption": t.caption, "row_label": t.row_label,
            "horizons_s": list(HORIZON_ROWS), "significance": significance,
            "groups": [{"label": g.label, "n": g.n, "n_split": g.n_split, "vehicles": g.vehicles,
                        "subset": g.subset, "columns": g.columns, "rmse_m": g.values, "rmse_ci": g.ci,
                        "rmse_std": g.std, "best": [sorted(g.best(r)) for r in range(len(HORIZON_ROWS))]}
                       for g in t.groups]}


def write_tables(tables: list[Table], out_dir) -> list[str]:
    """``<name>.md/.csv/.json/.tex`` per table plus ``tables.md`` with all of them; returns file names."""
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
