"""The benchmark's statistics over its evaluated variants: ratios to the physics baselines and the paired
comparisons. Every statistic of the benchmark's tables lives here (``render`` only formats).

- ``strongest_baseline``: per subset and horizon, the physics baseline (``cv``, ``cv_raw``, ``cv_speed``,
  ``ca``: ``evaluate.tables.PHYSICS``) with the lowest RMSE on that set; every "× baseline" figure is to
  it, named beside it (``ratio_to_baseline``). ``ratio_to_cv`` (to the Kalman CV) is kept as it was.
- ``pairwise``: every pair of the paper's five methods and the baselines (and each ensemble against its
  variant and the strongest baseline), per subset and horizon: the difference of RMSE, its 95 % interval
  from the two-level bootstrap (training seeds, then vehicles: ``evaluate.bootstrap``), its p-value and
  the Holm-adjusted p-value over the whole table (one family per evaluated set). A pair is called
  different only when the Holm-adjusted p-value is below 0.05 and the interval excludes zero; a subset
  with fewer than ``MIN_VEHICLES`` vehicles is flagged and never called different.
"""

from __future__ import annotations

from itertools import combinations
from typing import Any

import numpy as np

from trajpool.evaluate.bootstrap import difference_p_value, holm, resampled_difference
from trajpool.evaluate.resampling import percentile_interval
from trajpool.evaluate.samples import SampleErrors
from trajpool.evaluate.tables import BASELINES, FIVE, MIN_VEHICLES, PHYSICS

ALPHA = 0.05


def ratio_to_cv(results: dict[str, dict]) -> dict[str, dict[str, list[float | None]]]:
    """{variant: {subset: RMSE / CV's RMSE at 1–5 s}} (None where either is missing; {} without cv)."""
    cv = results.get("cv")
    if cv is None:
        return {}
    out: dict[str, dict[str, list[float | None]]] = {}
    for variant, res in results.items():
        out[variant] = {}
        for subset, sub in res["subsets"].items():
            base = (cv["subsets"].get(subset) or {}).get("rmse") or [None] * 5
            out[variant][subset] = [None if a is None or b in (None, 0) else a / b for a, b in zip(sub["rmse"], base)]
    return out


def strongest_baseline(results: dict[str, dict]) -> dict[str, list[str | None]]:
    """{subset: [the physics baseline with the lowest RMSE at 1–5 s, or None]} among those evaluated."""
    present = [b for b in PHYSICS if b in results]
    if not present:
        return {}
    out: dict[str, list[str | None]] = {}
    for subset in results[present[0]]["subsets"]:
        best: list[str | None] = []
        for h in range(5):
            vals = [(results[b]["subsets"][subset]["rmse"][h], b) for b in present
                    if results[b]["subsets"].get(subset) and results[b]["subsets"][subset]["rmse"][h] is not None]
            best.append(min(vals)[1] if vals else None)
        out[subset] = best
    return out


def ratio_to_baseline(results: dict[str, dict]) -> dict[str, Any]:
    """``{"baseline": {subset: [name] × 5}, "ratio": {variant: {subset: [RMSE / the strongest's] × 5}}}``."""
    strongest = strongest_baseline(results)
    ratios: dict[str, dict[str, list[float | None]]] = {}
    for variant, res in results.items():
        ratios[variant] = {}
        for subset, names in strongest.items():
            row = []
            for h, name in enumerate(names):
                a = res["subsets"].get(subset, {}).get("rmse", [None] * 5)[h]
                b = None if name is None else results[name]["subsets"][subset]["rmse"][h]
                row.append(None if a is None or b in (None, 0) else a / b)
            ratios[variant][subset] = row
    return {"baseline": strongest, "ratio": ratios}


def comparison_pairs(errors: dict[str, Any], strongest: dict[str, list[str | None]]) -> list[tuple[str, str]]:
    """The pairs of a pairs table: the five methods and the baselines among themselves, and each
    ensemble (``<variant>_ens<N>``) against its variant and against each physics baseline that is the
    strongest somewhere."""
    names = [v for v in (*FIVE, *BASELINES) if v in errors]
    pairs = list(combinations(names, 2))
    best = sorted({b for row in strongest.values() for b in row if b is not None and b in errors},
                  key=PHYSICS.index)
    for variant in names:
        ens = next((e for e in errors if e.startswith(f"{variant}_ens") and e[len(variant) + 4:].isdigit()), None)
        if ens is not None:
            pairs += [(ens, variant)] + [(ens, b) for b in best]
    return pairs


def pairwise(results: dict[str, dict], errors: dict[str, list[SampleErrors]], n_boot: int, seed: int,
             horizons: tuple[int, ...] = (3, 5)) -> list[dict[str, Any]]:
    """The pairs table (module docstring): one row per (subset, horizon, pair) with ``difference_m``,
    ``ci``, ``p``, ``p_holm``, ``seeds`` [a, b], ``vehicles``, ``small`` and the ``verdict``."""
    strongest = strongest_baseline(results)
    pairs = comparison_pairs(errors, strongest)
    names = sorted({n for pair in pairs for n in pair})
    rows = []
    for subset in results[names[0]]["subsets"] if names else ():
        vehicles = results[names[0]]["subsets"][subset].get("vehicles")
        small = vehicles is not None and vehicles < MIN_VEHICLES
        for a, b in pairs:
            point, replicates = resampled_difference(errors[a], errors[b], subset, n_boot=n_boot, seed=seed)
            ci, p = percentile_interval(replicates), difference_p_value(point, replicates)
            for h in horizons:
                ra, rb = results[a]["subsets"][subset]["rmse"][h - 1], results[b]["subsets"][subset]["rmse"][h - 1]
                lo, hi = (float(v) for v in ci[h - 1])
                if ra is None or rb is None or not (np.isfinite(lo) and np.isfinite(hi)):
                    continue
                rows.append({"subset": subset, "horizon_s": h, "a": a, "b": b, "difference_m": ra - rb,
                             "ci": [lo, hi], "p": float(p[h - 1]), "seeds": [len(errors[a]), len(errors[b])],
                             "vehicles": vehicles, "small": small})
    adjusted = holm([r["p"] for r in rows])
    for r, q in zip(rows, adjusted):
        r["p_holm"] = float(q)
        lo, hi = r["ci"]
        different = not r["small"] and q < ALPHA and (hi < 0 or lo > 0)
        r["verdict"] = ("a better" if hi < 0 else "b better") if different else "tie"
    return rows
