"""Lane changes seen by phase, and lane-change detection as this field reports it (docs/reference.md §7).

A left-change sample is any sample whose lane change lies within the next 5 s: one 4.9 s before the
crossing (the driver may not have decided yet) and one 0.1 s before it (the vehicle is half across)
count the same in the class's RMSE. ``lane_change_times`` gives every evaluated sample the time τ from t
to the crossing of its vehicle's nearest lane change (the first frame in the new lane; positive ahead),
and ``phase_table`` splits the lane-change classes by it, so that intention (before the vehicle moves
sideways) and execution are seen apart:

    before_2s         τ > 2 s            the change is ahead, more than 2 s away
    last_2s           0 < τ ≤ 2 s        the last 2 s before the crossing
    first_2s_after    −2 s ≤ τ ≤ 0       the first 2 s after it (samples of the keep class, mostly)
    after_2s          −5 s ≤ τ < −2 s    later

Each phase has the RMSE at 1–5 s with its lateral (x) and longitudinal (y) parts, n and vehicles; the
keep samples after a change carry the evaluation's keep weight, as in "overall".

``detection`` reports what a lane-change detector would: the lateral head's probability of the
direction is thresholded where 5 % of the keep samples (weighted) exceed it — a fixed false-alarm rate —
and a lane change counts as recognised when one of its samples before the crossing exceeds it; the
lead time is how long before the crossing it was first exceeded. Recall and mean lead time carry 95 %
intervals from a bootstrap over vehicles (and over training seeds for several, ``detection_intervals``).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from trajpool.constants import CLASS_NAMES, FUT_FRAMES, LAT_NAMES, RAW_RATE_HZ
from trajpool.data.dataset import vehicle_keys
from trajpool.data.labels import merge_lane_mask
from trajpool.evaluate.metrics import NUM_SECONDS, STEPS_PER_SECOND
from trajpool.evaluate.resampling import (
    N_BOOT,
    check_same_samples,
    percentile_interval,
    resample_counts,
    seed_draws,
    subset_rng,
)

PHASES = {"before_2s": (2.0, math.inf), "last_2s": (0.0, 2.0), "first_2s_after": (-2.0, 0.0),
          "after_2s": (-FUT_FRAMES / RAW_RATE_HZ, -2.0)}  # τ in s: (low, high] before, [−2, 0] and [−5, −2) after
CHANGE_CLASSES = ("merge", "left", "right")
FALSE_ALARM_RATE = 0.05
HORIZON_STEPS = np.arange(STEPS_PER_SECOND - 1, NUM_SECONDS * STEPS_PER_SECOND, STEPS_PER_SECOND)  # 1 … 5 s


def lane_change_times(dataset, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(τ (n,) s, class code (n,) int8, event id (n,) int64) of samples ``indices``: the time from t to the
    crossing of the vehicle's nearest lane change within 5 s either way (NaN, 0, −1 without one)."""
    keys = dataset.sample_keys(np.asarray(indices, dtype=np.int64))
    ev = dataset.lane_change_events
    n = len(keys["frame"])
    tau, cls, event = np.full(n, np.nan, np.float32), np.zeros(n, np.int8), np.full(n, -1, np.int64)
    if n == 0 or len(ev["frame"]) == 0:
        return tau, cls, event
    ev_veh = vehicle_keys(np.asarray(ev["recording"]), np.asarray(ev["vehicle"]))
    ev_frame = np.asarray(ev["frame"], dtype=np.int64)
    order = np.lexsort((ev_frame, ev_veh))
    ev_veh, ev_frame = ev_veh[order], ev_frame[order]
    direction = np.asarray(ev["direction"])[order]
    merge = merge_lane_mask(np.asarray(ev["from_lane"])[order], np.asarray(ev["recording"])[order],
                             dataset.recordings)
    ev_cls = np.where(direction > 0, CLASS_NAMES.index("right"),
                      np.where(merge, CLASS_NAMES.index("merge"), CLASS_NAMES.index("left"))).astype(np.int8)
    veh = vehicle_keys(keys["recording"], keys["vehicle"])
    frame = np.asarray(keys["frame"], dtype=np.int64)
    # the vehicle's events sit in one run of the sorted list: the nearest is just before or at the insertion point
    lo, hi = np.searchsorted(ev_veh, veh, "left"), np.searchsorted(ev_veh, veh, "right")
    pos = _insertion(ev_veh, ev_frame, veh, frame)
    best = np.full(n, -1, np.int64)
    best_gap = np.full(n, np.inf)
    for cand in (pos - 1, pos):
        ok = (cand >= lo) & (cand < hi)
        gap = np.where(ok, np.abs(ev_frame[np.clip(cand, 0, len(ev_frame) - 1)] - frame), np.inf)
        better = gap < best_gap
        best, best_gap = np.where(better, cand, best), np.where(better, gap, best_gap)
    near = best_gap <= FUT_FRAMES
    tau[near] = (ev_frame[best[near]] - frame[near]) / RAW_RATE_HZ
    cls[near] = ev_cls[best[near]]
    event[near] = order[best[near]]
    return tau, cls, event


def _insertion(ev_veh: np.ndarray, ev_frame: np.ndarray, veh: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """Position of (veh, frame) among the events sorted by (vehicle, frame): one search on a combined key
    (the vehicles ranked, so that a rank and a frame fit one int64)."""
    _, rank = np.unique(np.concatenate((ev_veh, veh)), return_inverse=True)
    ev_key = rank[:len(ev_veh)].astype(np.int64) * (1 << 32) + ev_frame
    key = rank[len(ev_veh):].astype(np.int64) * (1 << 32) + frame
    return np.searchsorted(ev_key, key, "left")


def _phase_rows(errors, cls_name: str, phase: str) -> np.ndarray:
    low, high = PHASES[phase]
    tau = errors.lc_tau
    if phase == "first_2s_after":
        in_phase = (tau >= low) & (tau <= high)
    elif phase == "after_2s":
        in_phase = (tau >= low) & (tau < high)
    else:
        in_phase = (tau > low) & (tau <= high)
    return in_phase & (errors.lc_cls == CLASS_NAMES.index(cls_name))


def _rmse(sq: np.ndarray, w: np.ndarray) -> list[float | None]:
    """(n, 25) squared errors (NaN masked) and (n,) weights → RMSE at 1–5 s (None without samples)."""
    out: list[float | None] = []
    for k in HORIZON_STEPS:
        col = sq[:, k].astype(np.float64)
        ok = ~np.isnan(col)
        total = float((w[ok]).sum())
        out.append(math.sqrt(float((col[ok] * w[ok]).sum()) / total) if total > 0 else None)
    return out


def phase_table(errors) -> dict[str, dict[str, dict[str, Any]]] | None:
    """{class: {phase: {"n", "vehicles", "rmse", "rmse_lat", "rmse_lon"}}} (module docstring); None when the
    errors hold no lane-change times."""
    if not errors.has_phases:
        return None
    w = errors.weights("overall")
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for cls_name in CHANGE_CLASSES:
        out[cls_name] = {}
        for phase in PHASES:
            rows = _phase_rows(errors, cls_name, phase)
            sq, lat = errors.sq_err[rows], errors.sq_lat[rows]
            out[cls_name][phase] = {"n": int(rows.sum()), "vehicles": int(len(np.unique(errors.group[rows]))),
                                    "rmse": _rmse(sq, w[rows]), "rmse_lat": _rmse(lat, w[rows]),
                                    "rmse_lon": _rmse(sq - lat, w[rows])}
    return out


def _weighted_quantile(values: np.ndarray, weights: np.ndarray, q: float) -> float:
    """The smallest value with at most 1 − q of the weight above it (a relative 1e-9 of slack, so that
    0.95 × 20 keeps 19 samples at or below it)."""
    order = np.argsort(values, kind="stable")
    cum = np.cumsum(weights[order])
    if len(cum) == 0 or cum[-1] <= 0:
        return math.nan
    at = np.searchsorted(cum, q * cum[-1] * (1 - 1e-9), "left")
    return float(values[order][min(at, len(cum) - 1)])


def _events(errors, prob: np.ndarray, cls_name: str, threshold: float
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vehicle of each event, recognised (bool), lead time s (NaN if not)) of the class's lane changes."""
    before = (errors.lc_cls == CLASS_NAMES.index(cls_name)) & (errors.lc_tau > 0)
    ids, inverse = np.unique(errors.lc_event[before], return_inverse=True)
    fired = prob[before] > threshold
    lead = np.full(len(ids), -np.inf)
    np.maximum.at(lead, inverse[fired], errors.lc_tau[before][fired].astype(np.float64))
    vehicle = np.zeros(len(ids), np.int64)
    vehicle[inverse] = errors.group[before]
    recognised = np.isfinite(lead)
    return vehicle, recognised, np.where(recognised, lead, np.nan)


def detection(errors, false_alarm_rate: float = FALSE_ALARM_RATE) -> dict[str, Any] | None:
    """Recall at a fixed false-alarm rate on keep samples and the mean lead time, per lane-change class
    (module docstring); None without the heads or the lane-change times."""
    if not (errors.has_maneuvers and errors.has_phases):
        return None
    keep = errors.cls == CLASS_NAMES.index("keep")
    w = errors.weights("overall")
    out: dict[str, Any] = {"false_alarm_rate": false_alarm_rate, "threshold": {}, "recall": {}, "lead_time_s": {},
                           "events": {}}
    for cls_name in CHANGE_CLASSES:
        assert errors.lat_prob is not None
        prob = errors.lat_prob[:, LAT_NAMES.index("right" if cls_name == "right" else "left")]
        threshold = _weighted_quantile(prob[keep], w[keep], 1.0 - false_alarm_rate)
        _, recognised, lead = _events(errors, prob, cls_name, threshold)
        out["threshold"][cls_name] = None if math.isnan(threshold) else threshold
        out["events"][cls_name] = int(len(recognised))
        out["recall"][cls_name] = float(recognised.mean()) if len(recognised) else None
        out["lead_time_s"][cls_name] = float(np.nanmean(lead)) if recognised.any() else None
    return out


def detection_intervals(members: Sequence[Any], n_boot: int = N_BOOT, seed: int = 0,
                        level: float = 0.95) -> dict[str, dict[str, list[float] | None]] | None:
    """``{"recall_ci": {class: [lo, hi]}, "lead_time_ci": {…}}``: 95 % intervals of the (seed-mean) recall and
    lead time, from a bootstrap over vehicles (over training seeds too for several members)."""
    members = check_same_samples(list(members), what="seed")
    first = members[0]
    if not (first.has_maneuvers and first.has_phases) or n_boot <= 0:
        return None
    vehicles = np.unique(first.group)
    counts = resample_counts(len(vehicles), n_boot, subset_rng(seed, "overall"))  # (B, V)
    draws = seed_draws(len(members), n_boot, seed, "overall")
    out: dict[str, dict[str, list[float] | None]] = {"recall_ci": {}, "lead_time_ci": {}}
    keep = first.cls == CLASS_NAMES.index("keep")
    w = first.weights("overall")
    for cls_name in CHANGE_CLASSES:
        recall_reps, lead_reps = [], []
        for m in members:
            assert m.lat_prob is not None  # every member evaluated like the first (check_same_samples)
            prob = m.lat_prob[:, LAT_NAMES.index("right" if cls_name == "right" else "left")]
            threshold = _weighted_quantile(prob[keep], w[keep], 1.0 - FALSE_ALARM_RATE)
            veh, recognised, lead = _events(m, prob, cls_name, threshold)
            v = np.searchsorted(vehicles, veh)
            per_n = np.bincount(v, minlength=len(vehicles)).astype(np.float64)
            per_rec = np.bincount(v, weights=recognised.astype(np.float64), minlength=len(vehicles))
            per_lead = np.bincount(v, weights=np.nan_to_num(lead), minlength=len(vehicles))
            with np.errstate(invalid="ignore", divide="ignore"):
                recall_reps.append((counts @ per_rec) / (counts @ per_n))
                lead_reps.append((counts @ per_lead) / (counts @ per_rec))
        for key, reps in (("recall_ci", recall_reps), ("lead_time_ci", lead_reps)):
            stat = np.take_along_axis(np.stack(reps, axis=1), draws, axis=1).mean(1)  # (B,)
            lo, hi = percentile_interval(stat[:, None], level)[0]
            out[key][cls_name] = [float(lo), float(hi)] if math.isfinite(lo) and math.isfinite(hi) else None
    return out
