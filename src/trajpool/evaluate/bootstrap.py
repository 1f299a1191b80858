"""Uncertainty of the RMSE: a two-level bootstrap over training seeds and vehicles, and paired comparisons.

A vehicle's samples (one per frame, overlapping 5 s futures) are strongly correlated, so resampling
samples would understate the spread; the unit resampled is the vehicle, (recording, vehicle).

Method (percentile bootstrap, 95 % by default):
- per subset, the vehicles with at least one sample in it; per vehicle the (weighted) sum of squared
  errors and the (weighted) count of valid samples at each future step (the keep weight of a
  stratified evaluation applies in "overall");
- B resamples of V vehicles with replacement as a (B × V) matrix of multinomial counts; one matrix
  product gives every resample's sums and counts, hence its RMSE under either horizon convention —
  no Python loop over resamples or samples;
- the interval is the (2.5, 97.5) percentiles of the resampled statistic. It is undefined (NaN here,
  null in JSON) with fewer than two vehicles, with no resamples, or where the RMSE itself is.
The random stream of a subset is ``SeedSequence([seed, subset code])``: the same seed resamples the
same vehicles for every model evaluated on the same samples, which is what makes comparisons *paired*
(``paired_difference_ci``) and lets a list of training seeds share each resample.

Seeds, the first level: a single training seed says little about a pooling, since training noise can
move an RMSE by as much as the differences the paper reports. A model given as k training seeds
(k ≥ 2) is resampled at both levels: each replicate draws k of its seeds with replacement (its own
stream, ``SeedSequence([seed, subset code, group])``), then the vehicles as above, and the statistic is
the mean over the drawn seeds of their RMSE on the drawn vehicles. So an interval, and a paired
difference between two trained models, covers "another set of training runs" as well as "another set
of test vehicles" (with k = 3 seeds the seed level has few distinct draws and a variance (k − 1)/k of the
seeds' own: intervals are if anything narrow at that level). A deterministic model (a physics baseline)
or an ensemble is one member. ``combine_seeds`` reports the mean over seeds, their spread (``rmse_std``,
ddof = 1) and this interval.
"""

from __future__ import annotations

import copy
import math
import warnings
from typing import Any, Sequence

import numpy as np

from trajpool.evaluate.maneuvers import auroc_intervals
from trajpool.evaluate.metrics import HORIZONS, NUM_SECONDS, STEPS_PER_SECOND, _by_horizon, finite_or_none
from trajpool.evaluate.phases import detection_intervals
from trajpool.evaluate.resampling import (
    LEVEL,
    N_BOOT,
    Errors,
    as_members,
    check_same_samples,
    percentile_interval,
    resample_counts,
    seed_draws,
    seed_mean,
    subset_rng,
)
from trajpool.evaluate.samples import SUBSETS, SampleErrors

__all__ = ["SampleErrors", "combine_seeds", "difference_p_value", "holm", "paired_difference_ci",
           "resampled_difference", "rmse_ci", "rmse_cis"]

MATMUL_BLOCK = 1 << 22  # count-matrix entries per matrix product (32 MiB): bounds memory, few BLAS calls
# (many small products are pathological for multithreaded OpenBLAS on a busy machine: 100× slower)


def horizon_steps(horizon: str) -> np.ndarray:
    """Future steps the horizon convention reads: the five at 1–5 s (deo) or all 25 (bucket)."""
    if horizon not in HORIZONS:
        raise ValueError(f"unknown horizon {horizon!r}; valid: {', '.join(HORIZONS)}")
    if horizon == "deo":
        return np.arange(STEPS_PER_SECOND - 1, NUM_SECONDS * STEPS_PER_SECOND, STEPS_PER_SECOND)
    return np.arange(NUM_SECONDS * STEPS_PER_SECOND)


def rmse_of(sums: np.ndarray, counts: np.ndarray, horizon: str) -> np.ndarray:
    """(…, T) sums of squared error and counts at ``horizon_steps(horizon)`` → (…, 5) RMSE in metres."""
    with np.errstate(invalid="ignore", divide="ignore"):
        per_step = np.where(counts > 0, np.sqrt(sums / np.where(counts > 0, counts, 1)), np.nan)
    return per_step if horizon == "deo" else _by_horizon(per_step, horizon)


def vehicle_sums(errors: SampleErrors, subset: str, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vehicle ids (V,), sums (V, T), counts (V, T)): weighted squared-error sums and valid-sample counts
    per vehicle of ``subset`` at ``steps``, vehicles in ascending id order."""
    rows = np.flatnonzero(errors.rows(subset))
    rows = rows[np.argsort(errors.group[rows], kind="stable")]
    group = errors.group[rows]
    sq = errors.sq_err[rows][:, steps].astype(np.float64)
    w = errors.weights(subset)[rows][:, None]
    valid = ~np.isnan(sq)
    if len(group) == 0:
        return group, np.zeros((0, len(steps))), np.zeros((0, len(steps)))
    starts = np.flatnonzero(np.r_[True, group[1:] != group[:-1]])
    sums = np.add.reduceat(np.where(valid, sq, 0.0) * w, starts, axis=0)
    counts = np.add.reduceat(valid * w, starts, axis=0)
    return group[starts], sums, counts


def resampled_rmse(members: Sequence[SampleErrors], subset: str, horizon: str = "deo", n_boot: int = N_BOOT,
                   seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(point (k, 5), resamples (n_boot, k, 5)): the RMSE of each of k members on the full subset and on
    every vehicle resample, the same resamples for all members (which must share their samples)."""
    members = check_same_samples(members)
    steps = horizon_steps(horizon)
    parts = [vehicle_sums(m, subset, steps) for m in members]
    k, t, v = len(members), len(steps), len(parts[0][0])
    stacked = np.concatenate([np.concatenate((s, c), axis=1) for _, s, c in parts], axis=1)  # (V, k·2T)
    point = _member_rmse(stacked.sum(0, keepdims=True), k, t, horizon)[0]
    if n_boot <= 0 or v < 2:
        return point, np.full((max(n_boot, 0), k, NUM_SECONDS), np.nan)
    rng = subset_rng(seed, subset)
    block = max(1, MATMUL_BLOCK // v)
    resampled = np.empty((n_boot, stacked.shape[1]))
    for lo in range(0, n_boot, block):  # one block unless the (B × V) count matrix is large
        resampled[lo:lo + block] = resample_counts(v, min(block, n_boot - lo), rng) @ stacked
    return point, _member_rmse(resampled, k, t, horizon)


def _member_rmse(stacked: np.ndarray, k: int, t: int, horizon: str) -> np.ndarray:
    """(B, k·2T) per-member [sums | counts] → (B, k, 5) RMSE."""
    x = stacked.reshape(len(stacked), k, 2, t)
    return rmse_of(x[:, :, 0], x[:, :, 1], horizon)


def rmse_ci(errors: Errors, subset: str = "overall", horizon: str = "deo", n_boot: int = N_BOOT, seed: int = 0,
            level: float = LEVEL) -> np.ndarray:
    """(5, 2) bootstrap interval of the RMSE of ``subset``: over vehicles, and for a list of training
    seeds over seeds too (of the mean over seeds, module docstring)."""
    members = as_members(errors)
    point, boot = resampled_rmse(members, subset, horizon, n_boot, seed)
    out = percentile_interval(seed_mean(boot, seed_draws(len(members), len(boot), seed, subset)), level)
    out[np.isnan(point.mean(0))] = np.nan
    return out


def rmse_cis(errors: Errors, horizon: str = "deo", n_boot: int = N_BOOT, seed: int = 0,
             level: float = LEVEL) -> dict[str, np.ndarray]:
    """``rmse_ci`` of every subset ("overall", "keep", "merge", "left", "right")."""
    return {subset: rmse_ci(errors, subset, horizon, n_boot, seed, level) for subset in SUBSETS}


def resampled_difference(a: Errors, b: Errors, subset: str = "overall", horizon: str = "deo",
                         n_boot: int = N_BOOT, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(point (5,), replicates (n_boot, 5)) of RMSE(a) − RMSE(b) on the same samples: both on the same
    vehicle resamples, each list of training seeds resampled at the seed level on its own stream."""
    ma, mb = as_members(a), as_members(b)
    point, boot = resampled_rmse(ma + mb, subset, horizon, n_boot, seed)
    ka, n = len(ma), len(boot)
    diff = (seed_mean(boot[:, :ka], seed_draws(ka, n, seed, subset, group=1))
            - seed_mean(boot[:, ka:], seed_draws(len(mb), n, seed, subset, group=2)))
    return point[:ka].mean(0) - point[ka:].mean(0), diff


def paired_difference_ci(a: Errors, b: Errors, subset: str = "overall", horizon: str = "deo", n_boot: int = N_BOOT,
                         seed: int = 0, level: float = LEVEL) -> np.ndarray:
    """(5, 2) interval of RMSE(a) − RMSE(b) on the same samples (``resampled_difference``): ``a`` and
    ``b`` may each be a list of training seeds (the statistic is then the difference of the seed means,
    resampled at both levels). An interval below zero: a is significantly better."""
    point, diff = resampled_difference(a, b, subset, horizon, n_boot, seed)
    out = percentile_interval(diff, level)
    out[np.isnan(point)] = np.nan
    return out


def difference_p_value(point: np.ndarray, replicates: np.ndarray) -> np.ndarray:
    """(5,) two-sided p-value of a zero difference: 2 Φ(−|d| / se), se the replicates' standard
    deviation (the normal approximation of the bootstrap distribution: it resolves the small p-values
    that a Holm adjustment over hundreds of tests needs, which 1,000 percentile replicates cannot);
    NaN where undefined, 0 where the replicates do not vary and d ≠ 0."""
    with np.errstate(invalid="ignore", divide="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a horizon with < 2 finite replicates: NaN, said below
        se = np.nanstd(replicates, axis=0, ddof=1) if len(replicates) > 1 else np.full_like(point, np.nan)
        z = np.abs(point) / se
    p = np.array([math.erfc(v / math.sqrt(2)) if np.isfinite(v) else np.nan for v in np.ravel(z)]).reshape(z.shape)
    p = np.where((se == 0) & np.isfinite(point), np.where(point == 0, 1.0, 0.0), p)
    return np.where(np.isfinite(point), p, np.nan)


def holm(p_values: Sequence[float]) -> np.ndarray:
    """Holm's step-down adjustment of a family of p-values (NaN left out and kept NaN): the k-th smallest
    of m is multiplied by m − k + 1, made monotone, capped at 1. Rejecting where it is below α keeps the
    family-wise error rate at α."""
    p = np.asarray(p_values, dtype=np.float64)
    out = np.full(p.shape, np.nan)
    ok = np.flatnonzero(np.isfinite(p))
    m = len(ok)
    if m == 0:
        return out
    order = ok[np.argsort(p[ok], kind="stable")]
    adjusted = np.maximum.accumulate(np.minimum(1.0, (m - np.arange(m)) * p[order]))
    out[order] = adjusted
    return out


def interval_json(interval: np.ndarray, point: Sequence[float | None] | None = None) -> list[list[float] | None]:
    """(5, 2) → ``[[low, high] | null] × 5``: null where undefined or where the point value is null."""
    out: list[list[float] | None] = []
    for k, (lo, hi) in enumerate(np.asarray(interval, dtype=np.float64)):
        missing = point is not None and point[k] is None
        out.append(None if missing or not (np.isfinite(lo) and np.isfinite(hi)) else [float(lo), float(hi)])
    return out


# --- several training seeds of one variant -----------------------------------------------------------

MEAN_KEYS = ("rmse", "nll", "ade", "fde", "min_ade", "min_fde", "rmse_lat", "rmse_lon")  # seed means, per subset


def _mean(values: Sequence[Any]) -> Any:
    """Element-wise mean of numbers / equal-shape lists; None where any seed has None (no samples)."""
    if any(v is None for v in values):
        return None
    if isinstance(values[0], (list, tuple)):
        return [_mean([v[i] for v in values]) for i in range(len(values[0]))]
    return finite_or_none(float(np.mean(values)))


def _std(values: Sequence[float | None]) -> float | None:
    """Sample standard deviation (ddof = 1) over seeds; None when a seed has no value."""
    present = [v for v in values if v is not None]
    if len(present) < len(values) or len(values) < 2:
        return None
    return finite_or_none(float(np.std(present, ddof=1)))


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

    Each subset: ``rmse`` (and nll, ade, fde, min_ade, min_fde, rmse_lat, rmse_lon) the mean over seeds,
    ``rmse_std`` [5] the sample std over seeds, ``rmse_ci`` the vehicle-bootstrap interval of the seed-mean RMSE. Also
    ``maneuver_accuracy``, ``confusion`` and ``maneuver_metrics`` (each precision, recall, AUROC and ECE)
    are means over seeds (so confusion entries may be fractional; a metric null for any seed stays null),
    and so are ``phases``, ``point_conventions`` and the lane-change ``detection`` (whose intervals are
    two-level).
    The registered sample metrics (``subsets.*.metrics``) are means over seeds too.
    ``per_seed`` keeps each seed's RMSE per subset (and its training record). One seed: that result
    unchanged, plus ``"seeds"``. ``ValueError`` when the seeds were not evaluated on the same samples.
    """
    _check(results, errors, seeds)
    if len(results) == 1:
        return {**copy.deepcopy(results[0]), "seeds": [int(seeds[0])]}
    out = copy.deepcopy(results[0])
    out.pop("scenes", None)  # seed 0's alone; the caller combines the seeds' scenes (``evaluate.scenes``)
    out["seeds"] = [int(s) for s in seeds]
    horizon = out["horizon"]
    for name in SUBSETS:
        entries = [r["subsets"][name] for r in results]
        entry = out["subsets"][name]
        for key in MEAN_KEYS:
            if all(key in e for e in entries):
                entry[key] = _mean([e[key] for e in entries])
            else:  # a seed evaluated before the key existed (``rmse_lat``): no seed mean to give
                entry.pop(key, None)
        entry["rmse_std"] = [_std([e["rmse"][k] for e in entries]) for k in range(len(entry["rmse"]))]
        entry["rmse_ci"] = interval_json(rmse_ci(errors, name, horizon, n_boot, ci_seed), entry["rmse"])
        if all("metrics" in e for e in entries):  # the registered sample metrics, averaged like the rest
            entry["metrics"] = _mean_dicts([e["metrics"] for e in entries])
        else:  # a seed evaluated before they existed: no seed-mean to give
            entry.pop("metrics", None)
    out["maneuver_accuracy"] = _mean_dicts([r.get("maneuver_accuracy") for r in results])
    out["confusion"] = _mean_confusion([r.get("confusion") for r in results])
    if any("maneuver_metrics" in r for r in results):  # results written before it keep their layout
        out["maneuver_metrics"] = _mean_nested([r.get("maneuver_metrics") for r in results])
        intervals = auroc_intervals(errors, n_boot, ci_seed) if out["maneuver_metrics"] else None
        for head, per_class in (intervals or {}).items():  # the seed-mean AUROC's two-level interval
            out["maneuver_metrics"][head]["auroc_ci"] = per_class
        found = (out["maneuver_metrics"] or {}).get("lat", {}).get("detection")
        spans = detection_intervals(errors, n_boot, ci_seed) if found else None
        if found and spans:  # the seed-mean recall's and lead time's two-level intervals
            found.update(spans)
    for key in ("phases", "point_conventions"):
        if any(key in r for r in results):
            out[key] = _mean_nested([r.get(key) for r in results])
    out["bootstrap"] = {**(out.get("bootstrap") or {}), "resamples": int(n_boot), "seed": int(ci_seed),
                        "statistic": "mean over seeds of the RMSE",
                        "levels": ["training seeds", "vehicles"]}
    out["per_seed"] = [{"seed": int(s), "rmse": {name: r["subsets"][name]["rmse"] for name in SUBSETS},
                        **{k: r[k] for k in ("training", "checkpoint") if k in r}}
                       for s, r in zip(seeds, results)]
    return out


def _mean_dicts(values: list[dict[str, Any] | None]) -> dict[str, Any] | None:
    """{"lat", "lon"} accuracies averaged over seeds; None when any seed has none."""
    present = [v for v in values if v is not None]
    if len(present) < len(values):
        return None
    return {k: _mean([v.get(k) for v in present]) for k in present[0]}


def _mean_nested(values: list[Any]) -> Any:
    """Nested dicts of numbers (``maneuver_metrics``) averaged leaf by leaf over seeds, keys from the
    first; None where any seed has None (or lacks the key)."""
    if any(v is None for v in values):
        return None
    if all(isinstance(v, dict) for v in values):
        return {k: _mean_nested([v.get(k) for v in values]) for k in values[0]}
    return _mean(values)


def _mean_confusion(values: list[dict[str, Any] | None]) -> dict[str, Any] | None:
    """The confusion object with every matrix averaged over seeds (labels kept from the first)."""
    present = [v for v in values if v is not None]
    if len(present) < len(values):
        return None
    out = copy.deepcopy(present[0])
    for key in ("lat", "lon"):
        out[key] = np.mean([v[key] for v in present], axis=0).tolist()
    if isinstance(out.get("weighted"), dict):
        out["weighted"] = {k: np.mean([v["weighted"][k] for v in present], axis=0).tolist() for k in ("lat", "lon")}
    return out

