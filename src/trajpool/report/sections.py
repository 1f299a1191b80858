"""The report's tables, as (header, rows) of strings: RMSE with the multimodal metrics per subset, its
lateral and longitudinal parts, the lane-change phases, lane-change detection and maneuver recognition.

Optional parts of an evaluation (``phases``, ``maneuver_metrics.lat.detection``, ``metrics.miss_rate_2m``,
``rmse_lat``) give a table where present and nothing where absent (older results, models without them);
a malformed value is a dash, never an error.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from trajpool.constants import LAT_NAMES, LON_NAMES
from trajpool.formatting import DASH, fmt
from trajpool.report.figures import HORIZONS_S, subset_stats
from trajpool.report.naming import count, display

MISS_METRIC = "miss_rate_2m"  # evaluate/sample_metrics: the best mode ends more than 2 m from the truth
MISS_THRESHOLD_M = 2.0
PHASE_NAMES = {"before_2s": "more than 2 s before the crossing", "last_2s": "the last 2 s before it",
               "first_2s_after": "the first 2 s after it", "after_2s": "2–5 s after it"}
MANEUVER_METRICS_HEADER = ["head", "class", "precision", "recall", "AUROC", "ECE"]
MANEUVER_METRICS_NOTE = ("Per class: precision and recall at the maneuver of the point prediction (the argmax "
                         "of each head), one-vs-rest AUROC of the predicted probability (0.5: no better than "
                         "chance), and per head the expected calibration error of the top label (10 bins). "
                         "Keep samples are weighted as in \"overall\".")
NUM_MODES = len(LAT_NAMES) * len(LON_NAMES)  # one per lateral × longitudinal maneuver
METRICS_NOTE = (f"minADE_K / minFDE_K: per sample the best of the model's K predicted modes (K = {NUM_MODES} with "
                "maneuver recognition, one per lateral × longitudinal maneuver; K = 1 without it, where they equal "
                f"ADE / FDE). MR@{MISS_THRESHOLD_M:g} m: the share of samples whose best mode ends more than "
                f"{MISS_THRESHOLD_M:g} m from the truth at the sample's last future step. NLL: nats per step at 5 s.")


def number(v: Any) -> float | None:
    """A finite number from a JSON value, else None (a malformed or older file shows a dash)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return None
    return float(v)


def modes(evaluation: Mapping[str, Any]) -> int | None:
    """K, the modes minADE / minFDE are taken over: 9 with maneuver recognition, 1 without."""
    flag = evaluation.get("maneuvers")
    if not isinstance(flag, bool):
        if "maneuver_accuracy" not in evaluation:
            return None
        flag = isinstance(evaluation.get("maneuver_accuracy"), dict)
    return NUM_MODES if flag else 1


def intervals(raw: Any, n: int) -> list[tuple[float, float] | None]:
    """An evaluation's ``rmse_ci`` as (low, high) per horizon; None where absent or malformed."""
    out: list[tuple[float, float] | None] = [None] * n
    if isinstance(raw, list):
        for k, c in enumerate(raw[:n]):
            if isinstance(c, (list, tuple)) and len(c) == 2 and all(isinstance(x, (int, float)) for x in c):
                out[k] = (float(c[0]), float(c[1]))
    return out


def _separated_best(values: list[float], cis: list[tuple[float, float] | None]) -> int | None:
    """The model whose interval lies below every other model's (all with a value need an interval)."""
    present = [i for i, v in enumerate(values) if np.isfinite(v)]
    known = {i: iv for i in present if (iv := cis[i]) is not None}
    if len(present) < 2 or len(known) < len(present):
        return None
    best = min(present, key=lambda i: values[i])
    if all(known[best][1] < known[i][0] for i in present if i != best):
        return best
    return None


def rmse_table(evals: Mapping[str, Mapping[str, Any]], subset: str,
               label: Callable[[str], str] = str) -> tuple[list[str], list[list[str]]]:
    """Rows per model: n, RMSE 1–5 s (m, "± half-width" of its 95 % interval where the evaluation has
    one), ADE, FDE, minADE_K, minFDE_K, K, the miss rate at 2 m and the NLL at 5 s.

    A best RMSE is bold only where the evaluations *show* it is best: every model of the column has an
    interval and the lowest one's lies entirely below all the others (non-overlapping 95 % intervals, a
    conservative test; the benchmark's tables use the sharper paired test). Without intervals, nothing
    is bold: a lower number alone is no evidence.
    """
    header = ["model", "n", "1 s", "2 s", "3 s", "4 s", "5 s", "ADE", "FDE", "minADE_K", "minFDE_K", "K",
              f"MR@{MISS_THRESHOLD_M:g} m", "NLL 5 s"]
    rows, values, cis = [], [], []
    for name, ev in evals.items():
        entry = (ev.get("subsets") or {}).get(subset) or {}
        n, rmse = subset_stats(ev, subset)
        nll = entry.get("nll") or [None] * 5
        ci = intervals(entry.get("rmse_ci"), len(rmse))
        values.append(rmse)
        cis.append(ci)
        k = modes(ev)
        miss = (entry.get("metrics") or {}).get(MISS_METRIC) if isinstance(entry.get("metrics"), dict) else None
        rows.append([label(name), count(n)] + [fmt(v) + (f" ± {(c[1] - c[0]) / 2:.2f}" if np.isfinite(v) and c else "")
                                             for v, c in zip(rmse, ci)] + [
            fmt(number(entry.get(key)) if n else None) for key in ("ade", "fde", "min_ade", "min_fde")] + [
            DASH if k is None else str(k), fmt(number(miss) if n else None),
            fmt(number(nll[-1]) if n and isinstance(nll, list) and nll else None)])
    for k in range(len(values[0]) if values else 0):
        best = _separated_best([v[k] for v in values], [c[k] for c in cis])
        if best is not None:
            rows[best][2 + k] = f"**{fmt(values[best][k])}**" + rows[best][2 + k][len(fmt(values[best][k])):]
    return header, rows


def lat_lon_table(evals: Mapping[str, Mapping[str, Any]], subset: str) -> tuple[list[str], list[list[str]]] | None:
    """Per model the RMSE at 1–5 s as "total (lateral / longitudinal)" (m); None where no evaluation has
    the parts (``rmse_lat``, ``rmse_lon``: results made before they existed)."""
    rows = []
    for name, ev in evals.items():
        n, total = subset_stats(ev, subset)
        _, lat = subset_stats(ev, subset, "rmse_lat")
        _, lon = subset_stats(ev, subset, "rmse_lon")
        if n == 0 or not np.isfinite(lat).any():
            continue
        rows.append([display(name)] + [f"{fmt(t)} ({fmt(a)} / {fmt(b)})" for t, a, b in zip(total, lat, lon)])
    if not rows:
        return None
    return ["model"] + [f"{h} s" for h in HORIZONS_S], rows


def phase_tables(evals: Mapping[str, Mapping[str, Any]],
                 names: Sequence[str] | None = None) -> list[tuple[str, list[str], list[list[str]]]]:
    """Per lane-change class (merge, left, right) with samples, a table of the models ``names`` (default:
    all) by phase around the crossing (``result["phases"][cls][phase]``): each cell the RMSE at 3 s / 5 s
    with its lateral / longitudinal parts at 5 s, the phase's samples and vehicles in its header. []
    when no evaluation has phases."""
    having = {n: ev["phases"] for n, ev in evals.items()
              if isinstance(ev.get("phases"), dict) and (names is None or n in names)}
    classes = list(dict.fromkeys(c for p in having.values() for c in p if isinstance(p.get(c), dict)))
    out = []
    for cls in classes:
        parts = [p[cls] for p in having.values() if isinstance(p.get(cls), dict)]
        phases = list(dict.fromkeys(ph for part in parts for ph in part))
        first: dict[str, Mapping[str, Any]] = {
            ph: next((part[ph] for part in parts if isinstance(part.get(ph), dict)), {}) for ph in phases}
        if not any(_int(first[ph].get("n")) for ph in phases):
            continue  # a class without samples
        header = ["model"] + [f"{PHASE_NAMES.get(ph, ph)} ({count(_int(first[ph].get('n')))} samples, "
                              f"{count(_int(first[ph].get('vehicles')))} vehicles)" for ph in phases]
        rows = []
        for name, p in having.items():
            cells = []
            for ph in phases:
                e = (p.get(cls) or {}).get(ph)
                if not isinstance(e, dict) or not e.get("n"):
                    cells.append(DASH)
                    continue
                total, lat, lon = (_at(e.get(k), 5) for k in ("rmse", "rmse_lat", "rmse_lon"))
                cells.append(f"{fmt(_at(e.get('rmse'), 3))} / {fmt(total)} ({fmt(lat)} / {fmt(lon)})")
            rows.append([display(name)] + cells)
        out.append((cls, header, rows))
    return out


def _int(v: Any) -> int | None:
    x = number(v)
    return None if x is None else int(x)


def _at(values: Any, h: int) -> float | None:
    return number(values[h - 1]) if isinstance(values, list) and len(values) >= h else None


def detection_table(evals: Mapping[str, Mapping[str, Any]]) -> tuple[list[str], list[list[str]], float | None] | None:
    """Per model with ``maneuver_metrics.lat.detection``: for each lane-change class the recall at the
    fixed false-alarm rate and the mean lead time (s), each with its interval; and that rate. None
    when no evaluation has it."""
    found = {n: d for n, ev in evals.items()
             if isinstance(d := ((ev.get("maneuver_metrics") or {}).get("lat") or {}).get("detection"), dict)}
    if not found:
        return None
    classes = list(dict.fromkeys(c for d in found.values() for c in (d.get("recall") or {})))
    header = ["model"] + [col for c in classes for col in (f"{c}: recall [95 %]", f"{c}: lead time (s) [95 %]")]
    rows = []
    for name, d in found.items():
        row = [display(name)]
        for c in classes:
            for key, ci_key in (("recall", "recall_ci"), ("lead_time_s", "lead_time_ci")):
                v = number((d.get(key) or {}).get(c))
                ci = (d.get(ci_key) or {}).get(c)
                ci_text = (f" [{fmt(number(ci[0]))}, {fmt(number(ci[1]))}]"
                           if isinstance(ci, (list, tuple)) and len(ci) == 2 else "")
                row.append(fmt(v) + (ci_text if v is not None else ""))
        rows.append(row)
    rates = {round(r, 6) if (r := number(d.get("false_alarm_rate"))) is not None else None for d in found.values()}
    return header, rows, rates.pop() if len(rates) == 1 else None


def maneuver_metric_rows(evaluation: Mapping[str, Any]) -> list[list[str]]:
    """Rows of ``MANEUVER_METRICS_HEADER`` from an evaluation's ``maneuver_metrics`` (one per head and
    class, the head's ECE on its first row); [] when it has none (no maneuver module, older JSON)."""
    metrics = evaluation.get("maneuver_metrics")
    if not isinstance(metrics, dict):
        return []
    rows: list[list[str]] = []
    for key, title in (("lat", "lateral"), ("lon", "longitudinal")):
        head = metrics.get(key)
        if not isinstance(head, dict):
            continue
        parts: dict[str, dict[str, Any]] = {}
        for k in ("precision", "recall", "auroc"):
            part = head.get(k)
            parts[k] = part if isinstance(part, dict) else {}
        names = list(dict.fromkeys(name for part in parts.values() for name in part))
        for i, name in enumerate(names):
            rows.append([title if i == 0 else "", name]
                        + [fmt(number(parts[k].get(name)), 2) for k in ("precision", "recall", "auroc")]
                        + [fmt(number(head.get("ece")), 3) if i == 0 else ""])
    return rows


def maneuver_metrics_table(evals: Mapping[str, Mapping[str, Any]],
                           names: Sequence[str]) -> tuple[list[str], list[list[str]]] | None:
    """One table for the variants ``names``: a row per head and class with each variant's "precision /
    recall / AUROC", and per head a row of its ECE (``maneuver_metric_rows``); None when none has them."""
    per = {n: maneuver_metric_rows(evals[n]) for n in names if n in evals}
    per = {n: rows for n, rows in per.items() if rows}
    if not per:
        return None
    keys: list[tuple[str, str]] = []
    cells: dict[str, dict[tuple[str, str], str]] = {}
    for name, rows in per.items():
        head = ""
        for row in rows:
            head = row[0] or head
            key = (head, row[1])
            keys += [key] if key not in keys else []
            cells.setdefault(name, {})[key] = " / ".join(row[2:5])
            if row[5]:
                cells[name][(head, "ECE")] = row[5]
    order = []
    for head in dict.fromkeys(h for h, _ in keys):
        order += [k for k in keys if k[0] == head] + [(head, "ECE")]
    out = [[head if i == 0 or order[i - 1][0] != head else "", cls] + [cells[n].get((head, cls), DASH) for n in per]
           for i, (head, cls) in enumerate(order)]
    return ["head", "class"] + [display(n) for n in per], out


def accuracy_name(evaluation: Mapping[str, Any], short: bool = False) -> str:
    """Which accuracy ``maneuver_accuracy`` is: with the keep samples of a stratified evaluation
    reweighted (as in "overall": the estimate for the whole split) or over the samples as evaluated."""
    w = number(evaluation.get("keep_weight"))
    if w is not None and w != 1.0:
        return "accuracy (keep reweighted)" if short else \
            f"accuracy with the keep samples reweighted ×{w:.3g}, as in overall (the estimate for the whole split)"
    if w == 1.0:
        return "accuracy (every sample)" if short else "accuracy over every sample of the split (none thinned)"
    return "accuracy"


def accuracy_rows(evals: Mapping[str, Mapping[str, Any]]) -> list[list[str]]:
    """Per model with maneuver recognition: its lateral and longitudinal accuracy."""
    return [[display(name), fmt(number((ev.get("maneuver_accuracy") or {}).get("lat")), 3),
             fmt(number((ev.get("maneuver_accuracy") or {}).get("lon")), 3)]
            for name, ev in evals.items() if isinstance(ev.get("maneuver_accuracy"), dict)]


def info_rows(pairs: Sequence[tuple[str, Any]]) -> list[list[str]]:
    """Key / value rows, the empty values left out."""
    return [[k, str(v)] for k, v in pairs if v not in (None, "", [], {})]

