"""One result from several training seeds of a variant, evaluated on the same test samples.

A single seed says little about a pooling: training noise can move an RMSE by as much as the
differences the paper reports. ``combine_seeds`` reports the mean over seeds, their spread
(``rmse_std``, sample std, ddof = 1) and a vehicle-bootstrap interval of the seed-mean RMSE, each
resample shared by every seed (``bootstrap.rmse_ci`` on the list), so both the test-set and the
training variation are visible.
"""

from __future__ import annotations

import copy
from typing import Any, Sequence

import numpy as np

from trajpool.evaluate.bootstrap import N_BOOT, check_same_samples, interval_json, rmse_ci
from trajpool.evaluate.metrics import finite_or_none
from trajpool.evaluate.samples import SUBSETS, SampleErrors

MEAN_KEYS = ("rmse", "nll", "ade", "fde", "min_ade", "min_fde")  # averaged over seeds, per subset


def _mean(values: Sequence[Any]) -> Any:
    """Element-wise mean of numbers / equal-shape lists; None where any seed has None (no samples)."""
    if any(v is None for v in values):
        return None
    if isinstance(values[0], (list, tuple)):
        return [_mean([v[i] for v in values]) for i in range(len(values[0]))]
    return finite_or_none(float(np.mean(values)))


def _std(values: Sequence[float | None]) -> float | None:
    """Sample standard deviation (ddof = 1) over seeds; None when a seed has no value."""
    if any(v is None for v in values) or len(values) < 2:
        return None
    return finite_or_none(float(np.std(values, ddof=1)))


def _check(results: Sequence[dict[str, Any]], errors: Sequence[SampleErrors], seeds: Sequence[int]) -> None:
    """Refuse inputs that are not one variant's seeds on the same samples."""
    if not (len(results) == len(errors) == len(seeds)) or not results:
        raise ValueError(f"combine_seeds needs one result and one SampleErrors per seed "
                         f"(got {len(results)} results, {len(errors)} errors, {len(seeds)} seeds)")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct, got {list(seeds)}")
    for key in ("model", "horizon", "split", "stride"):
        values = {str(r.get(key)) for r in results}
        if len(values) > 1:
            raise ValueError(f"the results to combine differ in {key!r}: {sorted(values)}")
    for i, (r, e) in enumerate(zip(results, errors)):
        if int(r["subsets"]["overall"]["n"]) != len(e):
            raise ValueError(f"seed {seeds[i]}: the result has {r['subsets']['overall']['n']} samples but its "
                             f"errors {len(e)}: pass each result with its own SampleErrors")
    check_same_samples(errors, what="seed")


def combine_seeds(results: list[dict[str, Any]], errors: list[SampleErrors], seeds: list[int],
                  n_boot: int = N_BOOT, ci_seed: int = 0) -> dict[str, Any]:
    """The per-variant result over training ``seeds`` (each ``results[i]`` with its ``errors[i]``).

    Each subset: ``rmse`` (and nll, ade, fde, min_ade, min_fde) the mean over seeds, ``rmse_std`` [5] the
    sample std over seeds, ``rmse_ci`` the vehicle-bootstrap interval of the seed-mean RMSE. Also
    ``maneuver_accuracy`` and ``confusion`` are means over seeds (so confusion entries may be fractional).
    ``per_seed`` keeps each seed's RMSE per subset (and its training record). One seed: that result
    unchanged, plus ``"seeds"``. ``ValueError`` when the seeds were not evaluated on the same samples.
    """
    _check(results, errors, seeds)
    if len(results) == 1:
        return {**copy.deepcopy(results[0]), "seeds": [int(seeds[0])]}
    out = copy.deepcopy(results[0])
    out["seeds"] = [int(s) for s in seeds]
    horizon = out["horizon"]
    for name in SUBSETS:
        entries = [r["subsets"][name] for r in results]
        entry = out["subsets"][name]
        for key in MEAN_KEYS:
            entry[key] = _mean([e.get(key) for e in entries])
        entry["rmse_std"] = [_std([e["rmse"][k] for e in entries]) for k in range(len(entry["rmse"]))]
        entry["rmse_ci"] = interval_json(rmse_ci(errors, name, horizon, n_boot, ci_seed), entry["rmse"])
    out["maneuver_accuracy"] = _mean_dicts([r.get("maneuver_accuracy") for r in results])
    out["confusion"] = _mean_confusion([r.get("confusion") for r in results])
    out["bootstrap"] = {**(out.get("bootstrap") or {}), "resamples": int(n_boot), "seed": int(ci_seed),
                        "statistic": "mean over seeds of the RMSE"}
    out["per_seed"] = [{"seed": int(s), "rmse": {name: r["subsets"][name]["rmse"] for name in SUBSETS},
                        **{k: r[k] for k in ("training", "checkpoint") if k in r}}
                       for s, r in zip(seeds, results)]
    return out


def _mean_dicts(values: list[dict[str, Any] | None]) -> dict[str, Any] | None:
    """{"lat", "lon"} accuracies averaged over seeds; None when any seed has none."""
    if any(v is None for v in values):
        return None
    return {k: _mean([v.get(k) for v in values]) for k in values[0]}


def _mean_confusion(values: list[dict[str, Any] | None]) -> dict[str, Any] | None:
    """The confusion object with every matrix averaged over seeds (labels kept from the first)."""
    if any(v is None for v in values):
        return None
    out = copy.deepcopy(values[0])
    for key in ("lat", "lon"):
        out[key] = np.mean([v[key] for v in values], axis=0).tolist()
    if isinstance(out.get("weighted"), dict):
        out["weighted"] = {k: np.mean([v["weighted"][k] for v in values], axis=0).tolist() for k in ("lat", "lon")}
    return out

