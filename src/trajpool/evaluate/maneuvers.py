"""Maneuver recognition under class imbalance: precision, recall, AUROC and calibration.

Lane changes are a few per cent of the samples, so accuracy says little ("lat acc 0.98" can be a head
that always answers *keep*). Per head (lateral keep/left/right, longitudinal constant/slowing/speeding,
``constants.LAT_NAMES`` / ``LON_NAMES`` order) the result object carries
``{"precision": {name: v}, "recall": {name: v}, "auroc": {name: v}, "ece": v}``, null where undefined:

- **precision / recall** of each class at the decision the point prediction uses: the argmax of the
  head's probabilities. The point prediction is the most probable of the 9 modes and
  P(m) = P(lat)·P(lon), so its maneuver is exactly (argmax lat, argmax lon). Precision is null for a
  class never predicted, recall for a class absent from the samples.
- **AUROC**, one-vs-rest on the predicted probability of the class: the probability that a random
  sample of the class scores higher than a random sample of the others, ties counting ½ (the
  Mann–Whitney statistic with mid-ranks), computed exactly from the sorted scores, no sampling. Null
  for a class absent from the samples, or when every sample is of that class.
- **balanced**: precision and recall at the prior-corrected decision argmax_k p_k / π_k, π being the
  head's class frequencies in the evaluated samples (weighted): a calibrated head that never answers
  *left* at the argmax still ranks lane changes (its AUROC), and this is the recall a user gets who
  trades keep precision for lane-change recall. An analysis field only: the point prediction keeps
  the argmax.
- **ECE** (expected calibration error) of the top label: the confidence c = max_k p_k of each sample
  goes to bin ⌊10 c⌋ of 10 equal-width bins on [0, 1] (c = 1 in the last bin); ECE = Σ_b (W_b / W) ·
  |accuracy_b − mean confidence_b|, the top label being the decision above. 0 means that, bin by bin,
  the head is right as often as it claims. Null without samples. With ~98 % keep samples by weight it
  says little about lane changes, hence
- **ece_class**, class-wise calibration: per class k, p_k of every sample binned the same way and
  Σ_b (W_b / W) · |frequency of k in b − mean p_k in b|: whether "20 % left" means left one time in five.
- **auroc_ci**: the 95 % interval of each AUROC from a bootstrap over vehicles (the samples of one
  vehicle are correlated), over training seeds too when several are given (``auroc_intervals``, the
  levels of ``evaluate.bootstrap``).

Weights: a stratified evaluation (``samples.stratified_indices``) thins the keep samples and weights
them by ``keep_weight`` in "overall"; every statistic here is computed with the same per-sample weights
(``SampleErrors.weights("overall")``), so it estimates the whole split — a keep weight of K is the same
as each evaluated keep sample appearing K times (pairs in the AUROC are weighted by the product of
their weights). The lateral class keep is the evaluation class keep, so the keep weight falls exactly
on the lateral keep samples.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from trajpool.constants import LAT_NAMES, LON_NAMES
from trajpool.evaluate.phases import detection, detection_intervals
from trajpool.evaluate.resampling import (
    check_same_samples,
    percentile_interval,
    resample_counts,
    seed_draws,
    subset_rng,
)

ECE_BINS = 10
HEADS = {"lat": LAT_NAMES, "lon": LON_NAMES}


def _weights(weights: np.ndarray | None, n: int) -> np.ndarray:
    """(n,) float64 sample weights, ones when ``None``; ``ValueError`` unless finite and ≥ 0."""
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    if len(w) != n or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError(f"sample weights must be {n} finite values ≥ 0")
    return w


def auroc(scores: np.ndarray, positive: np.ndarray, weights: np.ndarray | None = None) -> float:
    """Weighted one-vs-rest AUROC of ``scores`` (n,) for the ``positive`` (n,) bool samples; nan when
    either side has no weight.

    Exact: per distinct score, the positive weight times (the negative weight strictly below + ½ the
    negative weight tied with it), over W₊·W₋ — with unit weights the mid-rank Mann–Whitney U / (n₊ n₋).
    """
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    positive = np.asarray(positive, dtype=bool).reshape(-1)
    w = _weights(weights, len(scores))
    uniq, inv = np.unique(scores, return_inverse=True)
    w_pos = np.bincount(inv, weights=w * positive, minlength=len(uniq))
    w_neg = np.bincount(inv, weights=w * ~positive, minlength=len(uniq))
    total_pos, total_neg = w_pos.sum(), w_neg.sum()
    if total_pos <= 0 or total_neg <= 0:
        return math.nan
    below = np.cumsum(w_neg) - w_neg
    return float(np.sum(w_pos * (below + 0.5 * w_neg)) / (total_pos * total_neg))


def weighted_confusion(true: np.ndarray, pred: np.ndarray, weights: np.ndarray | None = None,
                       n: int = 3) -> np.ndarray:
    """(n, n) float64 Σ of weights per (true, predicted) pair, rows = true."""
    true = np.asarray(true, dtype=np.int64).reshape(-1)
    pred = np.asarray(pred, dtype=np.int64).reshape(-1)
    w = _weights(weights, len(true))
    return np.bincount(true * n + pred, weights=w, minlength=n * n).reshape(n, n)


def precision_recall(confusion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n, n) confusion (rows true) → (precision (n,), recall (n,)); nan where the class was never
    predicted (precision) or never occurs (recall)."""
    confusion = np.asarray(confusion, dtype=np.float64)
    diag = np.diag(confusion)
    predicted, actual = confusion.sum(0), confusion.sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        precision = np.where(predicted > 0, diag / np.where(predicted > 0, predicted, 1), np.nan)
        recall = np.where(actual > 0, diag / np.where(actual > 0, actual, 1), np.nan)
    return precision, recall


def expected_calibration_error(prob: np.ndarray, true: np.ndarray, weights: np.ndarray | None = None,
                               bins: int = ECE_BINS) -> float:
    """Top-label ECE of ``prob`` (n, k) against ``true`` (n,) with ``bins`` equal-width confidence bins
    (module docstring); nan without weight."""
    prob = np.asarray(prob, dtype=np.float64)
    true = np.asarray(true, dtype=np.int64).reshape(-1)
    w = _weights(weights, len(true))
    if w.sum() <= 0:
        return math.nan
    conf = prob.max(1)
    correct = (prob.argmax(1) == true).astype(np.float64)
    b = np.clip(np.floor(conf * bins).astype(np.int64), 0, bins - 1)
    gap = np.bincount(b, weights=w * correct, minlength=bins) - np.bincount(b, weights=w * conf, minlength=bins)
    return float(np.abs(gap).sum() / w.sum())


def classwise_calibration_error(prob: np.ndarray, true: np.ndarray, weights: np.ndarray | None = None,
                                bins: int = ECE_BINS) -> np.ndarray:
    """(k,) class-wise ECE of ``prob`` (n, k) against ``true`` (n,) (module docstring); nan without weight."""
    prob = np.asarray(prob, dtype=np.float64)
    true = np.asarray(true, dtype=np.int64).reshape(-1)
    w = _weights(weights, len(true))
    if w.sum() <= 0:
        return np.full(prob.shape[1], np.nan)
    out = np.empty(prob.shape[1])
    for k in range(prob.shape[1]):
        b = np.clip(np.floor(prob[:, k] * bins).astype(np.int64), 0, bins - 1)
        gap = np.bincount(b, weights=w * (true == k), minlength=bins) - np.bincount(b, weights=w * prob[:, k],
                                                                                   minlength=bins)
        out[k] = np.abs(gap).sum() / w.sum()
    return out


def _named(values: np.ndarray, names: Sequence[str]) -> dict[str, float | None]:
    """{class name: value}, nan → None (strict JSON)."""
    return {name: (float(v) if math.isfinite(v) else None) for name, v in zip(names, values)}


def head_metrics(prob: np.ndarray, true: np.ndarray, weights: np.ndarray | None,
                 names: Sequence[str]) -> dict[str, Any]:
    """``{"precision", "recall", "auroc": {name: v | None}, "ece": v | None}`` of one head."""
    prob = np.asarray(prob, dtype=np.float64)
    true = np.asarray(true, dtype=np.int64).reshape(-1)
    k = len(names)
    precision, recall = precision_recall(weighted_confusion(true, prob.argmax(1), weights, k))
    areas = np.array([auroc(prob[:, c], true == c, weights) for c in range(k)])
    ece = expected_calibration_error(prob, true, weights)
    prior = np.bincount(true, weights=_weights(weights, len(true)), minlength=k)
    corrected = np.where(prior > 0, prob / np.where(prior > 0, prior, 1.0), -np.inf)  # absent class: never
    b_precision, b_recall = precision_recall(weighted_confusion(true, corrected.argmax(1), weights, k))
    return {"precision": _named(precision, names), "recall": _named(recall, names),
            "auroc": _named(areas, names), "ece": float(ece) if math.isfinite(ece) else None,
            "ece_class": _named(classwise_calibration_error(prob, true, weights), names),
            "balanced": {"precision": _named(b_precision, names), "recall": _named(b_recall, names)}}


class _RankedScores:
    """One head's class scores sorted once, so that an AUROC under new sample weights (a bootstrap
    replicate) costs two ``bincount``s instead of a sort."""

    def __init__(self, scores: np.ndarray, positive: np.ndarray) -> None:
        uniq, self.inv = np.unique(np.asarray(scores, dtype=np.float64), return_inverse=True)
        self.size = len(uniq)
        self.positive = np.asarray(positive, dtype=bool)

    def auroc(self, w: np.ndarray) -> float:
        w_pos = np.bincount(self.inv, weights=w * self.positive, minlength=self.size)
        w_neg = np.bincount(self.inv, weights=w * ~self.positive, minlength=self.size)
        total_pos, total_neg = w_pos.sum(), w_neg.sum()
        if total_pos <= 0 or total_neg <= 0:
            return math.nan
        below = np.cumsum(w_neg) - w_neg
        return float(np.sum(w_pos * (below + 0.5 * w_neg)) / (total_pos * total_neg))


def auroc_intervals(members: Sequence[Any], n_boot: int = 1000, seed: int = 0,
                    level: float = 0.95) -> dict[str, dict[str, list[float] | None]] | None:
    """``{"lat": {class: [low, high] | None}, "lon": …}``: the AUROC's bootstrap interval over vehicles and,
    for several members (training seeds evaluated on the same samples), over seeds (each replicate: the
    mean AUROC of k seeds drawn with replacement, each on the replicate's vehicles). None without heads."""
    members = check_same_samples(list(members), what="seed")
    if not members[0].has_maneuvers or n_boot <= 0:
        return None
    first = members[0]
    _, vehicle = np.unique(first.group, return_inverse=True)
    counts = resample_counts(int(vehicle.max()) + 1 if len(vehicle) else 0, n_boot, subset_rng(seed, "overall"))
    draws = seed_draws(len(members), n_boot, seed, "overall")
    w = first.weights("overall")
    out: dict[str, dict[str, list[float] | None]] = {}
    for head, names in HEADS.items():
        out[head] = {}
        for c, name in enumerate(names):
            ranked = [_RankedScores(getattr(m, f"{head}_prob")[:, c], getattr(m, head) == c) for m in members]
            reps = np.array([[r.auroc(w * counts[b][vehicle]) for r in ranked] for b in range(n_boot)])  # (B, k)
            stat = np.take_along_axis(reps, draws, axis=1).mean(1)
            lo, hi = percentile_interval(stat[:, None], level)[0]
            out[head][name] = [float(lo), float(hi)] if math.isfinite(lo) and math.isfinite(hi) else None
    return out


def maneuver_metrics(errors, n_boot: int = 0, seed: int = 0) -> dict[str, Any] | None:
    """``{"lat": head_metrics, "lon": head_metrics}`` of a ``SampleErrors`` that holds the heads'
    probabilities (keep samples weighted by its keep weight), each head with ``auroc_ci`` from
    ``n_boot`` vehicle resamples (none with 0), and ``lat.detection`` when the errors hold the lane-change
    times; None without the heads (no maneuver module)."""
    if not errors.has_maneuvers:
        return None
    w = errors.weights("overall")
    out = {"lat": head_metrics(errors.lat_prob, errors.lat, w, HEADS["lat"]),
           "lon": head_metrics(errors.lon_prob, errors.lon, w, HEADS["lon"])}
    intervals = auroc_intervals([errors], n_boot, seed)
    for head in out:
        out[head]["auroc_ci"] = intervals[head] if intervals else {name: None for name in HEADS[head]}
    found = detection(errors)
    if found is not None:  # lane-change detection at a fixed false-alarm rate (``evaluate.phases``)
        spans = detection_intervals([errors], n_boot, seed)
        out["lat"]["detection"] = {**found, **(spans or {"recall_ci": {}, "lead_time_ci": {}})}
    return out
