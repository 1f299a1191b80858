"""Trajectory metrics as pure functions of tensors and masks (docs/reference.md §7).

Conventions (all errors in Cartesian metres relative to O, after converting polar outputs):
- ``deo`` horizon (default): RMSE at k s = sqrt(mean over samples that have future step 5k of the
  squared error at exactly that step (index 5k − 1)); NLL at k s = mean over the same samples of the
  per-step NLL at that step.
- ``bucket`` horizon (the seed paper's code): the per-step RMSEs (each over the samples having that
  step) of the five steps inside second k (indices 5k−5 … 5k−1) are averaged; NLL likewise (the mean
  of the five per-step mean NLLs). A step no sample has is left out of its bucket's mean.
- ADE of a sample = mean displacement over its valid future steps; FDE = the displacement at its last
  valid step (not necessarily 5 s: a track ending at 3 s contributes its 3 s error). Both are averaged
  over samples with at least one valid step. minADE / minFDE: the same per mode, minimised over the
  modes for each sample (ADE and FDE minimised separately), then averaged.
- ``rmse_lat`` / ``rmse_lon``: the RMSE of the lateral (x, across the lanes) and the longitudinal (y,
  along the road) error alone, same convention, so that rmse² = rmse_lat² + rmse_lon² per step: where a
  model's gain over another comes from (a lane change is a lateral error, a speed change a longitudinal
  one). Beyond the paper.
A horizon (or subset) without any valid sample is ``nan`` here and ``null`` in JSON.

Streaming form: ``SubsetSums`` holds float64 per-step sums and counts per evaluation class, so a whole
split is evaluated batch by batch in constant memory and shards can be added (or all-reduced).

Stratified evaluation (``evaluate --stride K`` thins only the keep samples) reweights per class:
``summarise(sums, class_weights=w)`` multiplies every sum of class c by ``w[c]`` before the ratios,
so "overall" (RMSE, NLL, ADE/FDE, minADE/minFDE and the maneuver accuracy) estimates the whole split.
A single class's metrics are ratios within the class and do not change. Sample counts ``n`` and the
``confusion`` counts stay the raw counts of the evaluated samples (integers); ``confusion["weighted"]``
holds the reweighted (estimated whole-split) counts the accuracy is computed from.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
import torch

from trajpool.constants import CLASS_NAMES, FUT_LEN

HORIZONS = ("deo", "bucket")
STEPS_PER_SECOND = 5  # model steps (0.2 s) per second
NUM_SECONDS = FUT_LEN // STEPS_PER_SECOND  # 5


def squared_error_xy(point_xy: torch.Tensor, fut_xy: torch.Tensor, fut_mask: torch.Tensor) -> torch.Tensor:
    """(B, 25, 2), (B, 25, 2), (B, 25) bool → (B, 25, 2) squared lateral and longitudinal error in m²,
    0 where masked."""
    return torch.where(fut_mask.unsqueeze(-1), (point_xy - fut_xy) ** 2, 0.0)


def squared_error(point_xy: torch.Tensor, fut_xy: torch.Tensor, fut_mask: torch.Tensor) -> torch.Tensor:
    """(B, 25, 2), (B, 25, 2), (B, 25) bool → (B, 25) ‖ŷ − y‖² in m², 0 where masked."""
    return squared_error_xy(point_xy, fut_xy, fut_mask).sum(-1)


def per_step_mean(values: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """(…, 25) sums and counts → (…, 25) means, nan where the count is 0."""
    values = np.asarray(values, dtype=np.float64)
    counts = np.asarray(counts, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, values / np.maximum(counts, 1), np.nan)


def _by_horizon(per_step: np.ndarray, horizon: str) -> np.ndarray:
    """(…, 25) per-step values (nan = no sample) → (…, 5) per second, under the horizon convention.

    Vectorised over leading axes so the bootstrap converts all resamples at once.
    """
    if horizon not in HORIZONS:
        raise ValueError(f"unknown horizon {horizon!r}; valid: {', '.join(HORIZONS)}")
    per_step = np.asarray(per_step, dtype=np.float64)
    if horizon == "deo":
        return per_step[..., STEPS_PER_SECOND - 1::STEPS_PER_SECOND][..., :NUM_SECONDS]
    buckets = per_step[..., : NUM_SECONDS * STEPS_PER_SECOND].reshape(
        *per_step.shape[:-1], NUM_SECONDS, STEPS_PER_SECOND)
    with warnings.catch_warnings():  # an all-nan bucket (no sample) is nan, as documented
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(buckets, axis=-1)


def rmse_from_sums(sq_sum: np.ndarray, count: np.ndarray, horizon: str = "deo") -> np.ndarray:
    """(25,) sum of squared errors and (25,) sample counts per step → (5,) RMSE in metres."""
    return _by_horizon(np.sqrt(per_step_mean(sq_sum, count)), horizon)


def nll_from_sums(nll_sum: np.ndarray, count: np.ndarray, horizon: str = "deo") -> np.ndarray:
    """(25,) sum of per-step NLLs (nats) and (25,) counts → (5,) mean NLL per horizon."""
    return _by_horizon(per_step_mean(nll_sum, count), horizon)


def rmse(point_xy: torch.Tensor, fut_xy: torch.Tensor, fut_mask: torch.Tensor,
         horizon: str = "deo") -> np.ndarray:
    """(B, 25, 2) point predictions vs (B, 25, 2) truth, (B, 25) mask → (5,) RMSE in metres at 1–5 s."""
    sq = squared_error(point_xy, fut_xy, fut_mask)
    return rmse_from_sums(sq.sum(0).double().cpu().numpy(), fut_mask.sum(0).cpu().numpy(), horizon)


def mean_nll(nll: torch.Tensor, fut_mask: torch.Tensor, horizon: str = "deo") -> np.ndarray:
    """(B, 25) per-step NLL in nats (any value, e.g. nan, where masked), (B, 25) mask → (5,)."""
    clean = torch.where(fut_mask, nll, torch.zeros_like(nll))
    return nll_from_sums(clean.sum(0).double().cpu().numpy(), fut_mask.sum(0).cpu().numpy(), horizon)


def displacement(points_xy: torch.Tensor, fut_xy: torch.Tensor) -> torch.Tensor:
    """(…, 25, 2) vs (B, 25, 2) broadcastable → (…, 25) Euclidean error in metres."""
    return torch.linalg.vector_norm(points_xy - fut_xy, dim=-1)


def ade_fde(disp: torch.Tensor, fut_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(B, [M,] 25) displacements, (B, 25) mask → per-sample (B, [M]) ADE, FDE, and (B,) has-any-step.

    FDE is taken at each sample's last valid step. Samples without valid steps get 0 (excluded by the
    returned flag).
    """
    mask = fut_mask if disp.dim() == 2 else fut_mask.unsqueeze(1)
    maskf = mask.to(disp.dtype)
    n = maskf.sum(-1)
    ade = (disp * maskf).sum(-1) / n.clamp_min(1)
    steps = torch.arange(fut_mask.shape[-1], device=fut_mask.device)
    last = torch.where(fut_mask, steps, torch.full_like(steps, -1)).max(-1).values.clamp_min(0)  # (B,)
    if disp.dim() == 2:
        fde = disp.gather(-1, last.view(-1, 1)).squeeze(-1)
    else:
        fde = disp.gather(-1, last.view(-1, 1, 1).expand(-1, disp.shape[1], 1)).squeeze(-1)
    return ade, fde, fut_mask.any(-1)


def confusion_matrix(true: torch.Tensor, pred: torch.Tensor, n: int = 3) -> np.ndarray:
    """(B,) true and predicted class ids → (n, n) int64 counts, rows = true, columns = predicted."""
    flat = (true.long() * n + pred.long()).cpu()
    return torch.bincount(flat, minlength=n * n).view(n, n).numpy().astype(np.int64)


def class_confusion(cls: torch.Tensor, true: torch.Tensor, pred: torch.Tensor, n: int = 3) -> np.ndarray:
    """(B,) evaluation class, true and predicted ids → (4, n, n) int64 confusion counts per class."""
    ncls = len(CLASS_NAMES)
    flat = ((cls.long() * n + true.long()) * n + pred.long()).cpu()
    return torch.bincount(flat, minlength=ncls * n * n).view(ncls, n, n).numpy().astype(np.int64)


def _zeros(*shape: int) -> np.ndarray:
    return np.zeros(shape, dtype=np.float64)


@dataclass
class SubsetSums:
    """Sufficient statistics per evaluation class (rows follow ``CLASS_NAMES``); add batches with ``add``."""

    sq_sum: np.ndarray = field(default_factory=lambda: _zeros(len(CLASS_NAMES), FUT_LEN))
    # the same per axis: [..., 0] lateral (x), [..., 1] longitudinal (y); sums to ``sq_sum``
    sq_axis_sum: np.ndarray = field(default_factory=lambda: _zeros(len(CLASS_NAMES), FUT_LEN, 2))
    nll_sum: np.ndarray = field(default_factory=lambda: _zeros(len(CLASS_NAMES), FUT_LEN))
    step_count: np.ndarray = field(default_factory=lambda: _zeros(len(CLASS_NAMES), FUT_LEN))
    n: np.ndarray = field(default_factory=lambda: _zeros(len(CLASS_NAMES)))  # samples per class
    n_valid: np.ndarray = field(default_factory=lambda: _zeros(len(CLASS_NAMES)))  # with ≥ 1 valid step
    ade_sum: np.ndarray = field(default_factory=lambda: _zeros(len(CLASS_NAMES)))
    fde_sum: np.ndarray = field(default_factory=lambda: _zeros(len(CLASS_NAMES)))
    min_ade_sum: np.ndarray = field(default_factory=lambda: _zeros(len(CLASS_NAMES)))
    min_fde_sum: np.ndarray = field(default_factory=lambda: _zeros(len(CLASS_NAMES)))
    # (class, true, predicted) counts: per evaluation class so that a stratified split can be reweighted
    lat_confusion: np.ndarray = field(default_factory=lambda: np.zeros((len(CLASS_NAMES), 3, 3), np.int64))
    lon_confusion: np.ndarray = field(default_factory=lambda: np.zeros((len(CLASS_NAMES), 3, 3), np.int64))
    has_maneuvers: bool = False
    # the registered sample metrics (``evaluate/sample_metrics``) summed per class, column k = name k
    metric_names: tuple[str, ...] = ()
    metric_sum: np.ndarray = field(default_factory=lambda: _zeros(len(CLASS_NAMES), 0))
    metric_n: np.ndarray = field(default_factory=lambda: _zeros(len(CLASS_NAMES), 0))

    def __post_init__(self) -> None:
        if self.metric_sum.shape[1] != len(self.metric_names):
            self.metric_sum = _zeros(len(CLASS_NAMES), len(self.metric_names))
            self.metric_n = _zeros(len(CLASS_NAMES), len(self.metric_names))

    def add(self, *, point_xy: torch.Tensor, modes_xy: torch.Tensor, nll: torch.Tensor,
            fut_xy: torch.Tensor, fut_mask: torch.Tensor, cls: torch.Tensor,
            lat: torch.Tensor | None = None, lon: torch.Tensor | None = None,
            lat_pred: torch.Tensor | None = None, lon_pred: torch.Tensor | None = None,
            metrics: dict[str, torch.Tensor] | None = None) -> None:
        """One batch: point (B, 25, 2) and per-mode (B, M, 25, 2) predictions in Cartesian metres,
        per-step NLL (B, 25), truth (B, 25, 2) with mask (B, 25), evaluation class (B,); ``metrics``:
        (B,) values of each of ``metric_names`` (NaN = undefined for that sample)."""
        ncls = len(CLASS_NAMES)
        onehot = torch.nn.functional.one_hot(cls.long(), ncls).double().cpu()  # (B, 4)
        maskd = fut_mask.double().cpu()
        sq_xy = squared_error_xy(point_xy, fut_xy, fut_mask)  # (B, 25, 2), once for both sums
        sq = sq_xy.sum(-1).double().cpu()  # = squared_error
        nl = torch.where(fut_mask, nll, torch.zeros_like(nll)).double().cpu()
        self.sq_sum += (onehot.T @ sq).numpy()
        self.sq_axis_sum += (onehot.T @ sq_xy.double().cpu().flatten(1)).numpy().reshape(self.sq_axis_sum.shape)
        self.nll_sum += (onehot.T @ nl).numpy()
        self.step_count += (onehot.T @ maskd).numpy()
        self.n += onehot.sum(0).numpy()
        ade, fde, valid = ade_fde(displacement(point_xy, fut_xy), fut_mask)
        m_ade, m_fde, _ = ade_fde(displacement(modes_xy, fut_xy.unsqueeze(1)), fut_mask)
        v = valid.double().cpu()
        for name, values in (("ade_sum", ade), ("fde_sum", fde), ("min_ade_sum", m_ade.min(1).values),
                             ("min_fde_sum", m_fde.min(1).values)):
            getattr(self, name)[:] += (onehot.T @ (values.double().cpu() * v)).numpy()
        self.n_valid += (onehot.T @ v).numpy()
        if lat_pred is not None and lon_pred is not None and lat is not None and lon is not None:
            self.has_maneuvers = True
            self.lat_confusion += class_confusion(cls, lat, lat_pred)
            self.lon_confusion += class_confusion(cls, lon, lon_pred)
        for k, name in enumerate(self.metric_names):
            values = (metrics or {})[name].double().cpu()
            finite = torch.isfinite(values)
            self.metric_sum[:, k] += (onehot.T @ torch.where(finite, values, 0.0)).numpy()
            self.metric_n[:, k] += (onehot.T @ finite.double()).numpy()

    def merge(self, other: "SubsetSums") -> "SubsetSums":
        """The sums of two shards (e.g. two ranks); returns a new object."""
        if self.metric_names != other.metric_names:
            raise ValueError(f"cannot merge sums of metrics {self.metric_names} and {other.metric_names}")
        out = SubsetSums(has_maneuvers=self.has_maneuvers or other.has_maneuvers, metric_names=self.metric_names)
        for name in self.array_names():
            setattr(out, name, getattr(self, name) + getattr(other, name))
        return out

    @staticmethod
    def array_names() -> tuple[str, ...]:
        return ("sq_sum", "sq_axis_sum", "nll_sum", "step_count", "n", "n_valid", "ade_sum", "fde_sum", "min_ade_sum",
                "min_fde_sum", "lat_confusion", "lon_confusion", "metric_sum", "metric_n")

    def subset(self, rows: list[int], weights: np.ndarray | None = None) -> dict:
        """Summary over the classes ``rows``: {"n", "rmse", "nll", "ade", …} as numpy / floats (nan = none).

        ``weights`` (4,) per class multiply every sum (stratified evaluation); ``n`` stays the raw count.
        """
        w = class_weight_vector(weights)[rows]
        pick = lambda a: np.tensordot(w, a[rows], axes=1)  # noqa: E731
        n_valid = float(pick(self.n_valid))
        mean = lambda s: float(pick(s) / n_valid) if n_valid > 0 else math.nan  # noqa: E731
        m_sum, m_n = pick(self.metric_sum), pick(self.metric_n)
        extra = {name: float(m_sum[k] / m_n[k]) if m_n[k] > 0 else math.nan for k, name in enumerate(self.metric_names)}
        return {"n": int(self.n[rows].sum()), "sq_sum": pick(self.sq_sum), "sq_axis_sum": pick(self.sq_axis_sum),
                "nll_sum": pick(self.nll_sum),
                "count": pick(self.step_count), "ade": mean(self.ade_sum), "fde": mean(self.fde_sum),
                "min_ade": mean(self.min_ade_sum), "min_fde": mean(self.min_fde_sum), "metrics": extra}


def class_weight_vector(weights: np.ndarray | None) -> np.ndarray:
    """(4,) float64 per-class weights; ones when ``None`` (an unstratified evaluation)."""
    if weights is None:
        return np.ones(len(CLASS_NAMES))
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (len(CLASS_NAMES),) or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError(f"class weights must be {len(CLASS_NAMES)} finite values ≥ 0, got {weights!r}")
    return w


def keep_class_weights(keep_weight: float) -> np.ndarray:
    """The (4,) class weights of a stratified evaluation: ``keep_weight`` for keep, 1 for the others."""
    w = np.ones(len(CLASS_NAMES))
    w[CLASS_NAMES.index("keep")] = float(keep_weight)
    return w


def finite_or_none(x: float) -> float | None:
    """JSON-safe number: nan/inf → None (an empty subset is ``null``, never 0 or NaN)."""
    x = float(x)
    return x if math.isfinite(x) else None


def summarise(sums: SubsetSums, horizon: str = "deo", class_weights: np.ndarray | None = None) -> dict:
    """The JSON-ready metrics object (docs/reference.md §7: ``subsets``, ``maneuver_accuracy``, confusions).

    ``class_weights`` (4,): see the module docstring (stratified evaluation); ``None`` = all ones.
    """
    w = class_weight_vector(class_weights)
    groups = {"overall": list(range(len(CLASS_NAMES)))}
    groups.update({name: [i] for i, name in enumerate(CLASS_NAMES)})
    subsets = {}
    for name, rows in groups.items():
        s = sums.subset(rows, w)
        empty = s["n"] == 0
        subsets[name] = {
            "n": s["n"],
            "rmse": [None if empty else finite_or_none(v) for v in rmse_from_sums(s["sq_sum"], s["count"], horizon)],
            "nll": [None if empty else finite_or_none(v) for v in nll_from_sums(s["nll_sum"], s["count"], horizon)],
            **{key: [None if empty else finite_or_none(v) for v in rmse_from_sums(s["sq_axis_sum"][:, axis], s["count"],
                                                                                  horizon)]
               for axis, key in enumerate(("rmse_lat", "rmse_lon"))},
            **{k: None if empty else finite_or_none(s[k]) for k in ("ade", "fde", "min_ade", "min_fde")},
        }
        if sums.metric_names:
            subsets[name]["metrics"] = {k: None if empty else finite_or_none(v) for k, v in s["metrics"].items()}
    out: dict = {"subsets": subsets, "maneuver_accuracy": None, "confusion": None}
    if sums.has_maneuvers:
        weighted = {key: np.tensordot(w, mat, axes=1) for key, mat in
                    (("lat", sums.lat_confusion), ("lon", sums.lon_confusion))}
        out["maneuver_accuracy"] = {key: finite_or_none(np.trace(mat) / mat.sum()) if mat.sum() > 0 else None
                                    for key, mat in weighted.items()}
        out["confusion"] = {"lat": sums.lat_confusion.sum(0).tolist(), "lon": sums.lon_confusion.sum(0).tolist(),
                            "rows": "true", "columns": "predicted",
                            "weighted": {key: mat.tolist() for key, mat in weighted.items()}}
    return out
