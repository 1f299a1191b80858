"""The benchmark's statistics over its evaluated variants: the ratio to constant velocity and the
paired comparisons. Every statistic of the benchmark's tables lives here (``render`` only formats)."""

from __future__ import annotations

from itertools import combinations
from typing import Any

import numpy as np

from trajpool.evaluate.bootstrap import paired_difference_ci
from trajpool.evaluate.samples import SampleErrors
from trajpool.evaluate.tables import BASELINES, FIVE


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


def pairwise(results: dict[str, dict], errors: dict[str, list[SampleErrors]], n_boot: int, seed: int,
             horizons: tuple[int, ...] = (3, 5)) -> list[dict[str, Any]]:
    """Every pair of the paper's five methods (and vlstm / cv / cv_raw when run), and each of their
    ensembles (``<variant>_ens<N>``) against its variant and cv, per subset and horizon: RMSE(a) − RMSE(b)
    with its 95 % paired vehicle-bootstrap interval on the same test samples."""
    names = [v for v in (*FIVE, *BASELINES) if v in errors]
    pairs = list(combinations(names, 2))
    for variant in names:
        ens = next((e for e in errors if e.startswith(f"{variant}_ens") and e[len(variant) + 4:].isdigit()), None)
        if ens is not None:
            pairs += [(ens, variant)] + ([(ens, "cv")] if "cv" in errors else [])
    rows = []
    for subset in results[names[0]]["subsets"] if names else ():
        for a, b in pairs:
            ci = paired_difference_ci(errors[a], errors[b], subset, n_boot=n_boot, seed=seed)
            for h in horizons:
                ra, rb = results[a]["subsets"][subset]["rmse"][h - 1], results[b]["subsets"][subset]["rmse"][h - 1]
                lo, hi = (float(v) for v in ci[h - 1])
                if ra is None or rb is None or not (np.isfinite(lo) and np.isfinite(hi)):
                    continue
                rows.append({"subset": subset, "horizon_s": h, "a": a, "b": b, "difference_m": ra - rb,
                             "ci": [lo, hi], "verdict": "a better" if hi < 0 else "b better" if lo > 0 else "tie"})
    return rows
