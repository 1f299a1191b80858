"""Report figures from result files: evaluation JSON objects and ``metrics.jsonl`` records.

Every function takes plain dicts/lists and returns a Matplotlib ``Figure`` drawn on the Agg canvas
(no pyplot, no global backend state), so figures can be made in tests and on headless machines.
RMSE values are metres, horizons seconds.
"""

from __future__ import annotations

import io
import math
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from trajpool.constants import CLASS_NAMES, LAT_NAMES, LON_NAMES

SUBSETS = ("overall",) + CLASS_NAMES  # the evaluation subsets, in table order
HORIZONS_S = (1, 2, 3, 4, 5)


def new_figure(width: float, height: float) -> Figure:
    """A figure on its own Agg canvas (PNG rendering without a display)."""
    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def figure_png(fig: Figure, dpi: int = 100) -> bytes:
    """The figure as PNG bytes."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def colour(j: int, n: int) -> Any:
    """Distinct colours for up to 60 series: tab10; tab20 above 10; tab20, tab20b and tab20c above 20
    (a benchmark with its ensembles draws 24)."""
    if n <= 10:
        return f"C{j % 10}"
    if n <= 20:
        return colormaps["tab20"](j % 20)
    return colormaps[("tab20", "tab20b", "tab20c")[(j // 20) % 3]](j % 20)


def _finite(values: Any) -> np.ndarray:
    """A float array where None/missing entries are NaN."""
    if values is None:
        return np.full(len(HORIZONS_S), np.nan)
    return np.array([np.nan if v is None else float(v) for v in values], dtype=float)


def subset_stats(evaluation: Mapping[str, Any], subset: str) -> tuple[int, np.ndarray]:
    """(n, rmse (5,) metres) of one subset; (0, NaNs) when the subset is absent or empty."""
    entry = (evaluation.get("subsets") or {}).get(subset) or {}
    n = int(entry.get("n") or 0)
    rmse = _finite(entry.get("rmse"))
    if n == 0:
        rmse = np.full(len(HORIZONS_S), np.nan)
    return n, rmse


def rmse_vs_horizon(evaluations: Mapping[str, Mapping[str, Any]],
                    subsets: Sequence[str] = SUBSETS) -> Figure:
    """One panel per subset: RMSE (m) against horizon (s), one line per model.

    ``evaluations`` maps a display label to an evaluation JSON object. An empty subset shows
    "no samples" instead of a line at zero.
    """
    cols = len(subsets)
    fig = new_figure(6.5, 4.0) if cols == 1 else new_figure(3.2 * cols, 3.2)
    axes = fig.subplots(1, cols, squeeze=False)[0]
    for ax, subset in zip(axes, subsets):
        drawn = False
        for j, (label, ev) in enumerate(evaluations.items()):
            n, rmse = subset_stats(ev, subset)
            if n == 0 or not np.isfinite(rmse).any():
                continue
            ax.plot(HORIZONS_S[: len(rmse)], rmse, marker="o", label=label, color=colour(j, len(evaluations)),
                    ls="--" if label.endswith("nomaneuver") else "-")
            drawn = True
        ns = {subset_stats(ev, subset)[0] for ev in evaluations.values()}
        ax.set_title(f"{subset} (n={'/'.join(str(n) for n in sorted(ns))})", fontsize=10)
        ax.set_xlabel("horizon (s)")
        ax.set_xticks(HORIZONS_S)
        ax.grid(alpha=0.3)
        if not drawn:
            ax.text(0.5, 0.5, "no samples", ha="center", va="center", transform=ax.transAxes)
    axes[0].set_ylabel("RMSE (m)")
    handles, labels = [], []
    for ax in axes:  # every model once, in the order given (a model may be absent from some panels)
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    order = [labels.index(lab) for lab in evaluations if lab in labels]
    handles, labels = [handles[i] for i in order], [labels[i] for i in order]
    if handles:
        fig.legend(handles, labels, loc="outside right center", fontsize=8)
    return fig


def _grouped_bars(groups: Sequence[str], labels: Sequence[str], height) -> tuple[Figure, Any, np.ndarray]:
    """A figure with one group of bars per ``groups`` entry, one bar per label, ``height(label, group)``
    tall ("n/a" where not finite); returns (figure, axes, group centres)."""
    fig = new_figure(min(14.0, max(6.0, 1.2 * len(groups) + 0.25 * len(labels) * len(groups))), 3.8)
    ax = fig.subplots()
    width = 0.8 / max(1, len(labels))
    x = np.arange(len(groups), dtype=float)
    for j, label in enumerate(labels):
        heights = np.array([height(label, g) for g in groups], dtype=float)
        pos = x + (j - (len(labels) - 1) / 2) * width
        ax.bar(pos, np.where(np.isfinite(heights), heights, 0.0), width, label=label, color=colour(j, len(labels)))
        for p in pos[~np.isfinite(heights)]:
            ax.text(p, 0, "n/a", ha="center", va="bottom", fontsize=7, rotation=90)
    return fig, ax, x


def _finish_bars(fig: Figure, ax: Any, x: np.ndarray, groups: Sequence[str], labels: Sequence[str],
                 ylabel: str, title: str) -> Figure:
    """Group names under the bars, the axis label and title, a grid and the legend."""
    ax.set_xticks(x, list(groups), fontsize=8)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    if labels:  # at most 14 entries a column: a benchmark with ensembles has 24, more than the height holds
        fig.legend(loc="outside right center", fontsize=8, ncols=math.ceil(len(labels) / 14))
    return fig


def rmse_bars(evaluations: Mapping[str, Mapping[str, Any]], horizon_s: int,
              subsets: Sequence[str] = SUBSETS) -> Figure:
    """Grouped bars: RMSE (m) at ``horizon_s`` per subset (groups) and model (bars)."""
    k = HORIZONS_S.index(horizon_s)
    labels = list(evaluations)
    fig, ax, x = _grouped_bars(list(subsets), labels,
                               lambda label, subset: subset_stats(evaluations[label], subset)[1][k])
    for i, subset in enumerate(subsets):
        if all(subset_stats(ev, subset)[0] == 0 for ev in evaluations.values()):
            ax.text(x[i], 0, "no samples", ha="center", va="bottom", rotation=90, fontsize=8)
    return _finish_bars(fig, ax, x, list(subsets), labels, f"RMSE at {horizon_s} s (m)",
                        f"RMSE at {horizon_s} s per maneuver class")


def ratio_bars(ratios: Mapping[str, Mapping[str, float]], horizon_s: int) -> Figure:
    """Grouped bars: RMSE relative to constant velocity at ``horizon_s`` (overall), one group per data
    set (in distribution, then each cross-scene set), one bar per model; the line at 1 is CV."""
    sets = list(ratios)
    labels = list(dict.fromkeys(v for per_set in ratios.values() for v in per_set))
    fig, ax, x = _grouped_bars(sets, labels, lambda label, name: ratios[name].get(label, np.nan))
    ax.axhline(1.0, color="black", lw=0.8, ls="--")
    return _finish_bars(fig, ax, x, sets, labels, f"RMSE at {horizon_s} s / CV",
                        f"In distribution and off the training scenes: RMSE at {horizon_s} s relative to CV")


def _series(records: Iterable[Mapping[str, Any]], key: str) -> tuple[np.ndarray, np.ndarray, str]:
    """(x, y, x-label) of one metric over the records that have it (x = step, else epoch, else index)."""
    xs, ys = [], []
    xkey = "index"
    for i, rec in enumerate(records):
        value = rec.get(key)
        if isinstance(value, (list, tuple)) and value:  # per-horizon values (RMSE at 1…5 s): the last one
            value = value[-1]
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            continue
        if "step" in rec:
            xs.append(float(rec["step"]))
            xkey = "step"
        elif "epoch" in rec:
            xs.append(float(rec["epoch"]))
            xkey = "epoch" if xkey == "index" else xkey
        else:
            xs.append(float(i))
        ys.append(float(value))
    return np.array(xs), np.array(ys), xkey


LOSS_KEYS = ("loss", "train_loss", "val_loss")
RMSE_KEYS = ("val_rmse", "val_rmse_5s", "val_rmse_3s", "rmse")


def metric_keys(records: Sequence[Mapping[str, Any]]) -> tuple[list[str], list[str]]:
    """The loss-like and RMSE-like numeric keys present in the records (best known names first)."""
    present: list[str] = []
    for rec in records:
        for k, v in rec.items():
            if isinstance(v, (list, tuple)) and v:
                v = v[-1]
            if isinstance(v, (int, float)) and not isinstance(v, bool) and k not in present:
                present.append(k)
    losses = [k for k in LOSS_KEYS if k in present] + sorted(
        k for k in present if "loss" in k and k not in LOSS_KEYS)
    rmses = [k for k in RMSE_KEYS if k in present] + sorted(
        k for k in present if "rmse" in k and k not in RMSE_KEYS)
    return losses, rmses


def training_curves(runs: Mapping[str, Sequence[Mapping[str, Any]]]) -> Figure:
    """Two panels: losses (train and validation) and validation RMSE (m), one colour per run.

    ``runs`` maps a run label to its ``metrics.jsonl`` records (dicts with ``step`` or ``epoch``).
    """
    fig = new_figure(11, 3.6)
    ax_loss, ax_rmse = fig.subplots(1, 2)
    colours = [colour(i, len(runs)) for i in range(len(runs))]
    styles = ["-", "--", ":", "-."]
    loss_keys: dict[str, str] = {}
    xlabel = "step"
    for col, (label, records) in zip(colours, runs.items()):
        losses, rmses = metric_keys(records)
        phases = list(dict.fromkeys(r.get("phase") for r in records))
        named = False
        for s, key in enumerate(losses[:4]):
            for phase in phases:  # MSE and NLL losses are different quantities: never join them by a line
                x, y, xlabel = _series([r for r in records if r.get("phase") == phase], key)
                if len(x):
                    ax_loss.plot(x, y, styles[s], color=col, marker="." if len(x) < 30 else None,
                                 label=None if named else label)  # one legend entry per run
                    named = True
        if losses:
            loss_keys.update({k: styles[i] for i, k in enumerate(losses[:4]) if k not in loss_keys})
        for key in rmses[:1]:
            x, y, xlabel = _series(records, key)
            if len(x):
                ax_rmse.plot(x, y, color=col, marker="o" if len(x) < 30 else None, label=label)
        switch = next((r.get("step") for r in records if r.get("phase") == "nll" and "step" in r), None)
        if switch is not None and any(r.get("phase") == "mse" for r in records):
            ax_loss.axvline(float(switch), color=col, lw=0.6, ls="-.", alpha=0.5)  # MSE → NLL phase change
    two_phases = any(r.get("phase") == "nll" for rs in runs.values() for r in rs) and \
        any(r.get("phase") == "mse" for rs in runs.values() for r in rs)
    style_names = {"-": "solid", "--": "dashed", ":": "dotted", "-.": "dash-dot"}
    keys_text = ", ".join(f"{style_names[st]} {k}" for k, st in loss_keys.items())
    ax_loss.set_title(("loss, MSE then NLL phase" if two_phases else "loss") + (f" ({keys_text})" if keys_text else ""),
                      fontsize=9)
    if two_phases:
        ax_loss.set_yscale("symlog", linthresh=1.0)  # MSE (m²) and NLL (nats, may be < 0) on one axis
    ax_rmse.set_title("validation RMSE at the longest horizon (m)")
    for ax in (ax_loss, ax_rmse):
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, ncols=2 if len(runs) > 6 else 1)
        else:
            ax.text(0.5, 0.5, "no records", ha="center", va="center", transform=ax.transAxes)
    return fig


def confusion_matrices(evaluation: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """The lateral/longitudinal confusion matrices (3×3 counts, rows = true) of an evaluation, if any.

    Accepted places: ``evaluation["confusion"]``, ``evaluation["confusion_matrices"]`` or inside
    ``evaluation["maneuver_accuracy"]`` (``{"lat": [[…]], "lon": [[…]]}`` or ``lat_confusion`` keys).
    """
    found: dict[str, np.ndarray] = {}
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
        if head not in found and isinstance(value, (list, tuple)):
            arr = np.asarray(value, dtype=float)
            if arr.shape == (3, 3):
                found[head] = arr
    return found


def confusion_figure(label: str, matrices: Mapping[str, np.ndarray]) -> Figure:
    """Row-normalised confusion matrices with counts (rows = true maneuver, columns = predicted)."""
    heads = [h for h in ("lat", "lon") if h in matrices]
    fig = new_figure(4.2 * len(heads), 3.8)
    axes = fig.subplots(1, len(heads), squeeze=False)[0]
    for ax, head in zip(axes, heads):
        counts = np.asarray(matrices[head], dtype=float)
        rows = counts.sum(axis=1, keepdims=True)
        frac = np.divide(counts, rows, out=np.zeros_like(counts), where=rows > 0)
        ax.imshow(frac, vmin=0, vmax=1, cmap="Blues")
        names = LAT_NAMES if head == "lat" else LON_NAMES
        ax.set_xticks(range(3), names, rotation=30)
        ax.set_yticks(range(3), names)
        ax.set_xlabel("predicted")
        ax.set_ylabel("true")
        for i in range(3):
            for j in range(3):
                ax.text(j, i, f"{frac[i, j]:.2f}\n({int(counts[i, j])})", ha="center", va="center",
                        fontsize=8, color="white" if frac[i, j] > 0.5 else "black")
        acc = counts.trace() / counts.sum() if counts.sum() else float("nan")
        ax.set_title(f"{label}: {'lateral' if head == 'lat' else 'longitudinal'} (acc {acc:.2f})", fontsize=9)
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
