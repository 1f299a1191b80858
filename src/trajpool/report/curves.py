"""Training curves from ``metrics.jsonl`` records: the loss of each phase on its own axis, and the
validation RMSE.

The MSE phase's loss (m², positive, falling over decades: a log axis) and the NLL phase's (nats, often
negative: a linear axis) are different quantities, so they never share an axis or a line. A variant
trained with several seeds is one colour, a line per seed; the legend sits outside the axes.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter

from trajpool.report.figures import LEGEND_FONT, looks, new_figure
from trajpool.report.naming import display

LOSS_KEYS = ("loss", "train_loss", "val_loss")
RMSE_KEYS = ("val_rmse", "val_rmse_5s", "val_rmse_3s", "rmse")
Records = Sequence[Mapping[str, Any]]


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


def metric_keys(records: Records) -> tuple[list[str], list[str]]:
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


def _seeds(runs: Mapping[str, Records | Sequence[Records]]) -> dict[str, list[Records]]:
    """{label: [records of each seed]}: a label given one record list is one seed."""
    out: dict[str, list[Records]] = {}
    for label, value in runs.items():
        seq: list[Any] = list(value)
        out[label] = [seq] if not seq or isinstance(seq[0], Mapping) else [list(s) for s in seq]
    return out


def _loss_series(records: Records) -> tuple[str | None, str | None]:
    """(training key, validation key): the per-step ``loss`` where logged, else ``train_loss``."""
    losses, _ = metric_keys(records)
    train = "loss" if "loss" in losses else "train_loss" if "train_loss" in losses else None
    return train, "val_loss" if "val_loss" in losses else None


def training_curves(runs: Mapping[str, Records | Sequence[Records]]) -> Figure:
    """Panels: the loss of each training phase (training line, validation per epoch as open circles)
    and the validation RMSE at the longest horizon (m), one colour per variant, one line per seed.

    ``runs`` maps a variant to its ``metrics.jsonl`` records, or to a list of them (one per seed).
    """
    seeds = _seeds(runs)
    phased = any(r.get("phase") == "nll" for rs in seeds.values() for recs in rs for r in recs)
    panels: list[tuple[str | None, str]] = [("mse", "MSE phase: loss (m², log scale)"),
                                            ("nll", "NLL phase: loss (nats)")] if phased else [(None, "training loss")]
    fig = new_figure(4.3 * (len(panels) + 1) + 1.8, 3.6)
    axes = list(fig.subplots(1, len(panels) + 1))
    style = looks(list(seeds))
    xlabel = "step"
    for label, per_seed in seeds.items():
        col = style[label].colour
        for records in per_seed:
            train, val = _loss_series(records)
            for ax, (phase, _) in zip(axes, panels):
                recs = [r for r in records if phase is None or r.get("phase") == phase]
                for key, kw in ((train, {"lw": 1.1, "alpha": 0.85}),
                                (val, {"ls": ":", "lw": 0.8, "marker": "o", "mfc": "white", "ms": 5})):
                    if key is None:
                        continue
                    x, y, xlabel = _series(recs, key)
                    if len(x):
                        ax.plot(x, y, color=col, **kw)
            _, rmses = metric_keys(records)
            for key in rmses[:1]:
                x, y, xlabel = _series(records, key)
                if len(x):
                    axes[-1].plot(x, y, color=col, marker="o", ms=4, lw=1.1)
    for ax, (phase, title) in zip(axes, panels):
        ax.set_title(title, fontsize=9)
        ys = [v for line in ax.get_lines() for v in np.asarray(line.get_ydata(), dtype=float)]
        if phase == "mse" and ys and min(ys) > 0:
            ax.set_yscale("log")  # labelled in plain numbers (0.5, 1, 2), never as powers of ten
            ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            ax.yaxis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:g}" if f"{v:g}"[0] in "1235" else ""))
    axes[-1].set_title("validation RMSE at the longest horizon (m)", fontsize=9)
    for ax in axes:
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
        if not ax.get_lines():
            ax.text(0.5, 0.5, "no records", ha="center", va="center", transform=ax.transAxes)
    handles = [Line2D([], [], color=style[label].colour, lw=2) for label in seeds]
    labels = [display(label) + (f" ({len(s)} seeds)" if len(s) > 1 else "") for label, s in seeds.items()]
    handles += [Line2D([], [], color="0.3", lw=1.1), Line2D([], [], color="0.3", ls=":", marker="o", mfc="white")]
    labels += ["training loss", "validation loss (per epoch)"]
    fig.legend(handles, labels, loc="outside right center", fontsize=LEGEND_FONT, frameon=False)
    return fig
