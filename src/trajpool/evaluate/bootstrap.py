"""Uncertainty of the RMSE: a cluster bootstrap over vehicles, and paired comparisons of models.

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
(``paired_difference_ci``) and lets a list of training seeds share each resample (the statistic is then
the mean over seeds of the RMSE).

Seeds (``combine_seeds``): a single training seed says little about a pooling, since training noise can
move an RMSE by as much as the differences the paper reports. The combined result reports the mean
over seeds, their spread (``rmse_std``, ddof = 1) and the interval of the seed-mean RMSE, so both the
test-set and the training variation are visible.
"""

from __future__ import annotations

import copy
from typing import Any, Sequence, Union

import numpy as np

from trajpool.evaluate.metrics import HORIZONS, NUM_SECONDS, STEPS_PER_SECOND, _by_horizon, finite_or_none
from trajpool.evaluate.samples import SUBSETS, SampleErrors

__all__ = ["SampleErrors", "combine_seeds", "paired_difference_ci", "rmse_ci", "rmse_cis"]

LEVEL = 0.95
N_BOOT = 1000
COUNT_BLOCK = 1 << 16  # count-matrix entries drawn and counted at once: stays in cache (3× faster than 1 << 22)
MATMUL_BLOCK = 1 << 22  # count-matrix entries per matrix product (32 MiB): bounds memory, few BLAS calls
# (many small products are pathological for multithreaded OpenBLAS on a busy machine: 100× slower)
Errors = Union[SampleErrors, Sequence[SampleErrors]]


def as_members(errors: Errors) -> list[SampleErrors]:
    """One SampleErrors or a list (training seeds of one model) → a non-empty list."""
    members = [errors] if isinstance(errors, SampleErrors) else list(errors)
    if not members or not all(isinstance(m, SampleErrors) for m in members):
        raise TypeError("expected a SampleErrors or a non-empty list of them")
    return members


def check_same_samples(members: Sequence[SampleErrors], what: str = "errors") -> list[SampleErrors]:
    """The members ordered by sample index; ``ValueError`` unless all were evaluated on the same samples."""
    ordered = [m.sorted() for m in members]
    first = ordered[0]
    for i, m in enumerate(ordered[1:], 1):
        if not first.same_samples(m):
            raise ValueError(
                f"{what} {i} was not evaluated on the same samples as {what} 0 ({len(m)} vs {len(first)} samples, "
                f"keep weight {m.keep_weight:g} vs {first.keep_weight:g}): evaluate every model on the same "
                "dataset, split and --stride")
    return ordered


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


def subset_rng(seed: int, subset: str) -> np.random.Generator:
    """The random stream of ``subset``: independent of which other subsets are resampled."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), SUBSETS.index(subset)]))


def resample_counts(n_vehicles: int, n_boot: int, rng: np.random.Generator) -> np.ndarray:
    """(n_boot, V) float64: how often each of V vehicles is drawn in each resample of V draws.

    Drawn and counted ``COUNT_BLOCK`` entries at a time (the random scatter of ``bincount`` stays in cache).
    """
    out = np.empty((n_boot, n_vehicles))
    rows = max(1, COUNT_BLOCK // max(n_vehicles, 1))
    for lo in range(0, n_boot, rows):  # blocks of resamples, not a loop over resamples
        b = min(rows, n_boot - lo)
        draws = rng.integers(0, n_vehicles, size=(b, n_vehicles))
        draws += np.arange(b)[:, None] * n_vehicles
        out[lo:lo + b] = np.bincount(draws.ravel(), minlength=b * n_vehicles).reshape(b, n_vehicles)
    return out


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


def percentile_interval(samples: np.ndarray, level: float = LEVEL) -> np.ndarray:
    """(B, 5) resampled statistic → (5, 2) [low, high] percentile interval; NaN where undefined.

    NaN resamples (a horizon no drawn vehicle reaches) are left out, as ``np.nanpercentile`` with linear
    interpolation does, but computed from one sort (``nanpercentile`` costs ~40 ms per call).
    """
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level}")
    samples = np.asarray(samples, dtype=np.float64)
    out = np.full((samples.shape[-1], 2), np.nan)
    if len(samples) == 0:
        return out
    ordered = np.sort(samples, axis=0)  # NaN last
    n_valid = (~np.isnan(samples)).sum(0)
    cols = np.flatnonzero(n_valid > 0)
    for j, q in enumerate(((1 - level) / 2, (1 + level) / 2)):  # two quantiles, vectorised over columns
        pos = q * (n_valid[cols] - 1)
        lo = np.floor(pos).astype(np.int64)
        hi = np.minimum(lo + 1, n_valid[cols] - 1)
        frac = pos - lo
        out[cols, j] = ordered[lo, cols] * (1 - frac) + ordered[hi, cols] * frac
    return out


def rmse_ci(errors: Errors, subset: str = "overall", horizon: str = "deo", n_boot: int = N_BOOT, seed: int = 0,
            level: float = LEVEL) -> np.ndarray:
    """(5, 2) vehicle-bootstrap interval of the RMSE of ``subset`` (of the mean over seeds for a list)."""
    point, boot = resampled_rmse(as_members(errors), subset, horizon, n_boot, seed)
    out = percentile_interval(boot.mean(1), level)
    out[np.isnan(point.mean(0))] = np.nan
    return out


def rmse_cis(errors: Errors, horizon: str = "deo", n_boot: int = N_BOOT, seed: int = 0,
             level: float = LEVEL) -> dict[str, np.ndarray]:
    """``rmse_ci`` of every subset ("overall", "keep", "merge", "left", "right")."""
    return {subset: rmse_ci(errors, subset, horizon, n_boot, seed, level) for subset in SUBSETS}


def paired_difference_ci(a: Errors, b: Errors, subset: str = "overall", horizon: str = "deo", n_boot: int = N_BOOT,
                         seed: int = 0, level: float = LEVEL) -> np.ndarray:
    """(5, 2) interval of RMSE(a) − RMSE(b) on the same samples, both on the same vehicle resamples.

    ``a`` and ``b`` may each be a list of training seeds: the statistic is then the mean over seeds of
    the RMSE, each seed on the same resample. An interval below zero: a is significantly better.
    """
    ma, mb = as_members(a), as_members(b)
    point, boot = resampled_rmse(ma + mb, subset, horizon, n_boot, seed)
    diff = boot[:, :len(ma)].mean(1) - boot[:, len(ma):].mean(1)
    out = percentile_interval(diff, level)
    out[np.isnan(point[:len(ma)].mean(0) - point[len(ma):].mean(0))] = np.nan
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
    are means over seeds (so confusion entries may be fractional; a metric null for any seed stays null).
    The registered sample metrics (``subsets.*.metrics``) are means over seeds too.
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
    out["bootstrap"] = {**(out.get("bootstrap") or {}), "resamples": int(n_boot), "seed": int(ci_seed),
                        "statistic": "mean over seeds of the RMSE"}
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

