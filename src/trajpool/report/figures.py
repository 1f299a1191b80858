"""Report figures from result files: evaluation JSON objects and ``metrics.jsonl`` records.

Every function takes plain dicts/lists and returns a Matplotlib ``Figure`` drawn on the Agg canvas
(no pyplot, no global backend state), so figures can be made in tests and on headless machines.
RMSE values are metres, horizons seconds. Evaluations are keyed by variant name (``polar_vr``), shown
by ``naming.display``; each variant keeps one look (colour, line style, marker) in every figure: the
Okabe–Ito palette, which colour-blind readers tell apart, for the trained models and black or grey with
their own dash pattern (and hatched bars) for the physics baselines.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from trajpool.constants import CLASS_NAMES, LAT_NAMES, LON_NAMES
from trajpool.evaluate.tables import MIN_VEHICLES
from trajpool.report.naming import NOMANEUVER, base_name, count, display, ensemble_members, is_physics

SUBSETS = ("overall",) + CLASS_NAMES  # the evaluation subsets, in table order
HORIZONS_S = (1, 2, 3, 4, 5)

# Okabe & Ito (2008), "Color universal design": distinct under the common colour-vision deficiencies
OKABE_ITO = ("#0072B2", "#E69F00", "#009E73", "#CC79A7", "#D55E00", "#56B4E9", "#F0E442")
MODEL_COLOURS = {"polar_vr": "#0072B2", "slstm": "#E69F00", "sgan": "#009E73", "polar": "#CC79A7",
                 "vlstm": "#D55E00", "csp": "#56B4E9"}
# (colour, dash, marker, bar hatch) per physics baseline: no two alike in any of them but the colour
BASELINE_LOOKS = {"cv": ("#000000", (0, (6, 2)), "s", "//"), "cv_raw": ("#000000", (0, (1, 1.5)), "X", ".."),
                  "cv_speed": ("#555555", (0, (6, 2, 1, 2)), "^", "\\\\"),
                  "ca": ("#555555", (0, (10, 2, 1, 2, 1, 2)), "P", "xx")}
LEGEND_FONT = 8


def new_figure(width: float, height: float) -> Figure:
    """A figure on its own Agg canvas (PNG rendering without a display)."""
    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def figure_png(fig: Figure, dpi: int = 100) -> bytes:
    """The figure as PNG bytes, cropped to what is drawn (a legend outside the axes is never cut)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight", pad_inches=0.05)
    return buf.getvalue()


def colour(j: int, n: int) -> Any:
    """Distinct colours for up to 60 anonymous series (lane maps, scripts): tab10; tab20 above 10;
    tab20, tab20b and tab20c above 20."""
    if n <= 10:
        return f"C{j % 10}"
    if n <= 20:
        return colormaps["tab20"](j % 20)
    return colormaps[("tab20", "tab20b", "tab20c")[(j // 20) % 3]](j % 20)


@dataclass(frozen=True)
class Look:
    """How one variant is drawn: line colour and dash, marker, and for a bar its hatch (baselines)."""

    colour: str
    ls: Any
    marker: str
    hatch: str | None = None


def looks(names: Sequence[str]) -> dict[str, Look]:
    """The look of each variant of a figure: a fixed colour per model (its variants without maneuvers
    dashed, its ensembles with diamonds), a fixed black/grey dash per physics baseline, and for names
    the report does not know the Okabe–Ito colours no known name of the figure uses."""
    out: dict[str, Look] = {}
    taken = {MODEL_COLOURS[base_name(n)] for n in names if base_name(n) in MODEL_COLOURS}
    free = [c for c in OKABE_ITO if c not in taken] or list(OKABE_ITO)
    unknown = 0
    for n in names:
        if is_physics(n):
            c, ls, marker, hatch = BASELINE_LOOKS[n]
            out[n] = Look(c, ls, marker, hatch)
            continue
        known = MODEL_COLOURS.get(base_name(n))
        c = known if known is not None else free[unknown % len(free)]
        unknown += known is None
        if ensemble_members(n) is not None:
            out[n] = Look(c, "-", "D")
        elif n.endswith(NOMANEUVER):
            out[n] = Look(c, (0, (4, 1.5)), "v")
        else:
            out[n] = Look(c, "-", "o")
    return out


def _finite(values: Any) -> np.ndarray:
    """A float array where None/missing entries are NaN."""
    if not isinstance(values, (list, tuple)):
        return np.full(len(HORIZONS_S), np.nan)
    return np.array([np.nan if not isinstance(v, (int, float)) else float(v) for v in values], dtype=float)


def subset_stats(evaluation: Mapping[str, Any], subset: str, key: str = "rmse") -> tuple[int, np.ndarray]:
    """(n, ``key`` (5,) metres: rmse, rmse_lat or rmse_lon) of one subset; (0, NaNs) when the subset
    is absent or empty."""
    entry = (evaluation.get("subsets") or {}).get(subset) or {}
    n = int(entry.get("n") or 0)
    values = _finite(entry.get(key))
    if n == 0:
        values = np.full(len(HORIZONS_S), np.nan)
    return n, values


def interval(evaluation: Mapping[str, Any], subset: str, k: int) -> tuple[float, float] | None:
    """The 95 % interval (``rmse_ci``) of the RMSE at horizon index ``k``; None where there is none."""
    raw = (((evaluation.get("subsets") or {}).get(subset) or {}).get("rmse_ci") or [None] * 5)
    c = raw[k] if isinstance(raw, list) and k < len(raw) else None
    if isinstance(c, (list, tuple)) and len(c) == 2 and all(isinstance(x, (int, float)) for x in c):
        return float(c[0]), float(c[1])
    return None


def subset_counts(evaluations: Mapping[str, Mapping[str, Any]], subset: str) -> tuple[int, int | None]:
    """(samples, distinct vehicles) of a subset from the first evaluation that has it: the same samples
    were evaluated for every variant."""
    for ev in evaluations.values():
        entry = (ev.get("subsets") or {}).get(subset) or {}
        if entry.get("n"):
            vehicles = entry.get("vehicles")
            return int(entry["n"]), int(vehicles) if isinstance(vehicles, (int, float)) else None
    return 0, None


def subset_title(evaluations: Mapping[str, Mapping[str, Any]], subset: str, sep: str = " ") -> str:
    """"left: 1,303 samples of 30 vehicles", flagged where fewer than ``MIN_VEHICLES`` vehicles."""
    n, vehicles = subset_counts(evaluations, subset)
    if n == 0:
        return f"{subset}: no samples"
    text = f"{subset}: {count(n)} samples" + ("" if vehicles is None else f"{sep}of {count(vehicles)} vehicles")
    if vehicles is not None and vehicles < MIN_VEHICLES:
        text += f"{sep}⚠ fewer than {MIN_VEHICLES} vehicles"
    return text


def _legend(fig: Figure, handles: list[Any], labels: list[str]) -> None:
    """One legend for the figure, outside the axes on the right (never over the data)."""
    if handles:
        fig.legend(handles, labels, loc="outside right center", fontsize=LEGEND_FONT,
                   ncols=math.ceil(len(labels) / 14), frameon=False)


def _line_handle(look: Look) -> Line2D:
    return Line2D([], [], color=look.colour, ls=look.ls, marker=look.marker, ms=5, lw=1.6)


def horizon_grid(evaluations: Mapping[str, Mapping[str, Any]], subsets: Sequence[str] = SUBSETS,
                 per_subset: Mapping[str, Sequence[str]] | None = None,
                 keys: Sequence[tuple[str, str]] = (("rmse", "RMSE (m)"),)) -> Figure:
    """Panels of RMSE (m) against horizon (s): one column per subset, one row per (key, y label)
    (``rmse``; ``rmse_lat`` and ``rmse_lon`` for the lateral and longitudinal parts), one line per
    variant. ``per_subset`` names the variants of each column (default: all); an empty subset shows
    "no samples" instead of a line at zero."""
    cols, rows = len(subsets), len(keys)
    fig = new_figure(6.5 + 1.8, 4.0) if cols == 1 and rows == 1 else new_figure(2.9 * cols + 1.8, 2.9 * rows + 0.5)
    axes = fig.subplots(rows, cols, squeeze=False, sharey="row" if rows > 1 else False)
    drawn_names: list[str] = []
    style = looks(list(evaluations))
    for r, (key, ylabel) in enumerate(keys):
        for c, subset in enumerate(subsets):
            ax = axes[r][c]
            names = [n for n in (per_subset or {}).get(subset, list(evaluations)) if n in evaluations]
            drawn = False
            for name in names:
                n, values = subset_stats(evaluations[name], subset, key)
                if n == 0 or not np.isfinite(values).any():
                    continue
                lk = style[name]
                ax.plot(HORIZONS_S[: len(values)], values, color=lk.colour, ls=lk.ls, marker=lk.marker, ms=4,
                        lw=1.6 if not is_physics(name) else 1.3)
                drawn = True
                if name not in drawn_names:
                    drawn_names.append(name)
            if r == 0:
                ax.set_title(subset_title(evaluations, subset, sep="\n" if cols > 1 else " "), fontsize=9)
            ax.set_xlabel("horizon (s)")
            ax.set_xticks(HORIZONS_S)
            ax.grid(alpha=0.3)
            if c == 0:
                ax.set_ylabel(ylabel)
            if not drawn:
                ax.text(0.5, 0.5, "no samples", ha="center", va="center", transform=ax.transAxes)
    order = [n for n in evaluations if n in drawn_names]
    _legend(fig, [_line_handle(style[n]) for n in order], [display(n) for n in order])
    return fig


def rmse_vs_horizon(evaluations: Mapping[str, Mapping[str, Any]], subsets: Sequence[str] = SUBSETS,
                    per_subset: Mapping[str, Sequence[str]] | None = None) -> Figure:
    """One panel per subset: RMSE (m) against horizon (s), one line per variant (``horizon_grid``)."""
    return horizon_grid(evaluations, subsets, per_subset)


def rmse_bars(evaluations: Mapping[str, Mapping[str, Any]], horizon_s: int, subsets: Sequence[str] = SUBSETS,
              per_subset: Mapping[str, Sequence[str]] | None = None) -> Figure:
    """Grouped bars: RMSE (m) at ``horizon_s`` per subset (groups) and variant (bars), each with the
    error bar of its 95 % interval (``rmse_ci``) where the evaluation has one; a group's label says
    its samples and vehicles."""
    k = HORIZONS_S.index(horizon_s)
    per = {s: [n for n in (per_subset or {}).get(s, list(evaluations)) if n in evaluations] for s in subsets}
    widest = max([len(v) for v in per.values()] + [1])
    fig = new_figure(min(15.0, 1.9 + len(subsets) * (0.5 + 0.28 * widest)), 4.2)
    ax = fig.subplots()
    width = 0.8 / widest
    style = looks(list(evaluations))
    shown: list[str] = []
    for i, subset in enumerate(subsets):
        names = per[subset]
        if all(subset_stats(evaluations[n], subset)[0] == 0 for n in names):
            ax.text(i, 0, "no samples", ha="center", va="bottom", fontsize=8)
            continue
        for j, name in enumerate(names):
            pos = i + (j - (len(names) - 1) / 2) * width
            n, values = subset_stats(evaluations[name], subset)
            v = values[k]
            if not np.isfinite(v):
                ax.text(pos, 0, "n/a", ha="center", va="bottom", fontsize=7, rotation=90)
                continue
            lk = style[name]
            ci = interval(evaluations[name], subset, k)
            yerr = None if ci is None else [[max(v - ci[0], 0.0)], [max(ci[1] - v, 0.0)]]
            ax.bar(pos, v, width, facecolor="white" if lk.hatch else lk.colour, edgecolor=lk.colour,
                   hatch=lk.hatch, lw=0.8, yerr=yerr, capsize=2, error_kw={"elinewidth": 0.9, "ecolor": "0.15"})
            if name not in shown:
                shown.append(name)
    ax.set_xticks(range(len(subsets)), [subset_title(evaluations, s, sep="\n") for s in subsets], fontsize=8)
    ax.set_ylabel(f"RMSE at {horizon_s} s (m)")
    ax.set_title(f"RMSE at {horizon_s} s per maneuver class (error bars: 95 % intervals)", fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    order = [n for n in evaluations if n in shown]
    handles = [Patch(facecolor="white" if style[n].hatch else style[n].colour, edgecolor=style[n].colour,
                     hatch=style[n].hatch) for n in order]
    _legend(fig, handles, [display(n) for n in order])
    return fig


def ratio_bars(ratios: Mapping[str, Mapping[str, float]], horizon_s: int,
               reference: str = "the strongest physics baseline") -> Figure:
    """Grouped bars: RMSE relative to ``reference`` at ``horizon_s`` (overall), one group per data
    set (in distribution, then each cross-scene set), one bar per variant; the line at 1 is the reference."""
    sets = list(ratios)
    names = list(dict.fromkeys(v for per_set in ratios.values() for v in per_set))
    style = looks(names)
    fig = new_figure(min(14.0, max(6.0, 1.2 * len(sets) + 0.25 * len(names) * len(sets))), 3.8)
    ax = fig.subplots()
    width = 0.8 / max(1, len(names))
    for j, name in enumerate(names):
        heights = np.array([ratios[s].get(name, np.nan) for s in sets], dtype=float)
        pos = np.arange(len(sets)) + (j - (len(names) - 1) / 2) * width
        lk = style[name]
        ax.bar(pos, np.where(np.isfinite(heights), heights, 0.0), width, facecolor="white" if lk.hatch else lk.colour,
               edgecolor=lk.colour, hatch=lk.hatch, lw=0.8, label=display(name))
        for p in pos[~np.isfinite(heights)]:
            ax.text(p, 0, "n/a", ha="center", va="bottom", fontsize=7, rotation=90)
    ax.axhline(1.0, color="black", lw=0.8, ls="--")
    ax.set_xticks(range(len(sets)), sets, fontsize=8)
    ax.set_ylabel(f"RMSE at {horizon_s} s / reference")
    ax.set_title(f"RMSE at {horizon_s} s relative to {reference} of each set (1: as good)", fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    _legend(fig, *ax.get_legend_handles_labels())
    return fig


def confusion_matrices(evaluation: Mapping[str, Any], weighted: bool = False) -> dict[str, np.ndarray]:
    """The lateral/longitudinal confusion matrices (3×3, rows = true) of an evaluation, if any: the
    counts of the evaluated samples, or with ``weighted`` the keep-reweighted ones (``confusion
    ["weighted"]``, what ``maneuver_accuracy`` is computed from; {} where the evaluation has none).

    Accepted places: ``evaluation["confusion"]``, ``evaluation["confusion_matrices"]`` or inside
    ``evaluation["maneuver_accuracy"]`` (``{"lat": [[…]], "lon": [[…]]}`` or ``lat_confusion`` keys).
    """
    found: dict[str, np.ndarray] = {}
    if weighted:
        part = (evaluation.get("confusion") or {}).get("weighted")
        candidates = [part]
    else:
        candidates = [evaluation.get("confusion"), evaluation.get("confusion_matrices"),
                      evaluation.get("maneuver_confusion"), evaluation.get("maneuver_accuracy")]
    for cand in candidates:
        if not isinstance(cand, Mapping):
            continue
        for head in ("lat", "lon"):
            for key in (head, f"{head}_confusion", f"confusion_{head}"):
                value = cand.get(key)
                if isinstance(value, (list, tuple)) and value and isinstance(value[0], (list, tuple)):
                    arr = np.asarray(value, dtype=float)
                    if arr.shape == (3, 3) and head not in found:
                        found[head] = arr
    for head in ("lat", "lon"):
        value = evaluation.get(f"{head}_confusion")
        if not weighted and head not in found and isinstance(value, (list, tuple)):
            arr = np.asarray(value, dtype=float)
            if arr.shape == (3, 3):
                found[head] = arr
    return found


def _confusion_panel(ax: Any, head: str, mat: np.ndarray, shown: np.ndarray, title: str, fontsize: float = 8) -> None:
    """One row-normalised confusion matrix, each cell its share and, in brackets, ``shown``'s count."""
    rows = mat.sum(axis=1, keepdims=True)
    frac = np.divide(mat, rows, out=np.zeros_like(mat), where=rows > 0)
    ax.imshow(frac, vmin=0, vmax=1, cmap="Blues")
    names = LAT_NAMES if head == "lat" else LON_NAMES
    ax.set_xticks(range(3), names, rotation=30, fontsize=fontsize)
    ax.set_yticks(range(3), names, fontsize=fontsize)
    ax.set_xlabel("predicted", fontsize=fontsize)
    ax.set_ylabel("true", fontsize=fontsize)
    for i in range(3):
        for j in range(3):
            ax.text(j, i, f"{frac[i, j]:.2f}\n({shown[i, j]:,.0f})", ha="center", va="center",
                    fontsize=fontsize - 1, color="white" if frac[i, j] > 0.5 else "black")
    ax.set_title(title, fontsize=fontsize + 1)


def _accuracy(mat: np.ndarray, accuracy: Mapping[str, float | None] | None, head: str) -> float:
    acc = (accuracy or {}).get(head)
    if isinstance(acc, (int, float)):
        return float(acc)
    return float(mat.trace() / mat.sum()) if mat.sum() else float("nan")


def confusion_figure(label: str, matrices: Mapping[str, np.ndarray], counts: Mapping[str, np.ndarray] | None = None,
                     accuracy: Mapping[str, float | None] | None = None, accuracy_name: str = "accuracy") -> Figure:
    """Row-normalised confusion matrices (rows = true maneuver, columns = predicted) of ``matrices``,
    each cell with its count from ``counts`` (default: ``matrices``'), the panel titled with the one
    accuracy given per head (default: the matrix's trace over its sum), named ``accuracy_name``."""
    return confusion_grid({label: (matrices, counts, accuracy)}, accuracy_name)


ConfusionEntry = tuple[Mapping[str, np.ndarray], Mapping[str, np.ndarray] | None, Mapping[str, float | None] | None]


def confusion_grid(entries: Mapping[str, ConfusionEntry], accuracy_name: str = "accuracy") -> Figure:
    """The confusion matrices of several variants side by side (a column each; rows lateral,
    longitudinal): {variant: (matrices, counts, accuracy)} as ``confusion_figure`` takes them."""
    heads = [h for h in ("lat", "lon") if any(h in m for m, _, _ in entries.values())]
    single = len(entries) == 1
    fig = new_figure(4.2 * len(heads), 3.9) if single else new_figure(2.7 * len(entries) + 0.4, 2.9 * len(heads))
    shape = (1, len(heads)) if single else (len(heads), len(entries))
    axes = fig.subplots(*shape, squeeze=False)
    for c, (label, (matrices, counts, accuracy)) in enumerate(entries.items()):
        for r, head in enumerate(heads):
            ax = axes[0][r] if single else axes[r][c]
            if head not in matrices:
                ax.set_axis_off()
                continue
            mat = np.asarray(matrices[head], dtype=float)
            shown = np.asarray((counts or matrices).get(head, mat), dtype=float)
            what = "lateral" if head == "lat" else "longitudinal"
            _confusion_panel(ax, head, mat, shown, f"{display(label)}: {what}\n{accuracy_name} "
                             f"{_accuracy(mat, accuracy, head):.3f}", fontsize=8 if single else 7)
    return fig


def lane_map_figure(lane_map: Any, path: Any) -> None:
    """The lane centres of a ``data.lanes.LaneMap``, one panel per road: x across, y along the road, a
    line per lane through its present bins (open markers: below the support), equal axes."""
    roads = list(lane_map.roads)
    fig = new_figure(4.0 * len(roads), 6.0)
    for i, name in enumerate(roads):
        ax = fig.add_subplot(1, len(roads), i + 1)
        sel = lane_map.road == i
        for j, lane in enumerate(np.unique(lane_map.lane[sel])):
            m = sel & (lane_map.lane == lane)
            y = (lane_map.ybin[m] + 0.5) * lane_map.bin_m
            present = lane_map.present[m]
            c = colour(j, 8)
            ax.plot(lane_map.centre[m][present], y[present], "o-", color=c, ms=3, label=f"lane {lane}")
            ax.plot(lane_map.centre[m][~present], y[~present], "o", mfc="none", color=c, ms=3)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(name)
        ax.set_xlabel("x (m, across)")
        ax.set_ylabel("y (m, along the road)")
        ax.legend(fontsize=7, loc="best")
    with open(path, "wb") as f:
        f.write(figure_png(fig))
