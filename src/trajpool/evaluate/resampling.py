"""The resampling primitives of every bootstrap (``evaluate.bootstrap`` for the RMSE, ``evaluate.maneuvers``
for the AUROC): vehicles drawn with replacement as multinomial counts, training seeds drawn with
replacement, and the percentile interval; the levels are described in ``evaluate.bootstrap``."""

from __future__ import annotations

from typing import Sequence, Union

import numpy as np

from trajpool.evaluate.samples import SUBSETS, SampleErrors

LEVEL = 0.95
N_BOOT = 1000
COUNT_BLOCK = 1 << 16  # count-matrix entries drawn and counted at once: stays in cache (3× faster than 1 << 22)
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


def seed_draws(k: int, n_boot: int, seed: int, subset: str, group: int = 1) -> np.ndarray:
    """(n_boot, k) indices of the k training seeds drawn with replacement in each replicate (the first
    level); all 0 for one member. ``group`` separates the streams of the models of one comparison."""
    if k <= 1:
        return np.zeros((max(n_boot, 0), max(k, 1)), dtype=np.int64)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), SUBSETS.index(subset), int(group)]))
    return rng.integers(0, k, size=(n_boot, k))


def seed_mean(boot: np.ndarray, draws: np.ndarray) -> np.ndarray:
    """(B, k, 5) per-member resampled RMSE and (B, k) seed draws → (B, 5) mean over the drawn seeds."""
    return np.take_along_axis(boot, draws[:, :, None], axis=1).mean(1)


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
