"""Which samples an evaluation scores, and the per-sample errors it keeps for the bootstrap.

Stratified evaluation: ``evaluate --stride K`` thins only the *keep* samples (frames
t ≡ 0 mod K, the rule of ``Dataset.split_indices(split, K)``); every merge, left and right sample of the
split is evaluated, because those classes are rare and their rows are the point of the tables. The
keep samples that are evaluated stand for all keep samples of the split: each carries the weight
(keep samples in the split) / (keep samples evaluated) ≈ K in "overall".

``SampleErrors`` is what the uncertainty estimates need and nothing more: per evaluated sample its
index, class, vehicle and squared error per future step, plus the keep weight. A vehicle is
(recording, vehicle) — its samples overlap in time, so they are resampled together. For a model with
maneuver recognition it also keeps each sample's lateral / longitudinal probabilities and true labels
(``maneuvers.maneuver_metrics``); these are optional, so files written before them (and
files of models without the heads) load with them absent. Also optional: the lateral part of each
squared error (``sq_lat``) and, for the lane-change phases and detection (``evaluate.phases``), each
sample's time to its vehicle's nearest lane change and that change's class. Their arrays are only ever
added to the ``.npz``, which older readers ignore, so the format version stays 1.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trajpool.constants import CLASS_NAMES, FUT_LEN, LAT_NAMES, LON_NAMES
from trajpool.data.dataset import vehicle_keys
from trajpool.io import read_format_npz, write_format_npz

KEEP = CLASS_NAMES.index("keep")
SUBSETS = ("overall",) + CLASS_NAMES  # the order of the result's "subsets"
FORMAT = "trajpool-sample-errors"
FORMAT_VERSION = 1
MANEUVER_FIELDS = ("lat", "lon", "lat_prob", "lon_prob")  # optional: all four or none
PHASE_FIELDS = ("sq_lat", "lc_tau", "lc_cls", "lc_event")  # optional: all four or none


def split_class_counts(dataset, split: str) -> np.ndarray:
    """(4,) int64 samples of each evaluation class in ``split`` (before any thinning)."""
    cls = np.asarray(dataset.samples["cls"])[dataset.split_indices(split)]
    return np.bincount(cls.astype(np.int64), minlength=len(CLASS_NAMES)).astype(np.int64)


def stratified_indices(dataset, split: str, stride: int = 1) -> tuple[np.ndarray, float]:
    """(ascending int64 sample indices, keep weight) of a stratified evaluation of ``split``.

    Keep samples are thinned to frames t ≡ 0 mod ``stride``; merge, left and right samples are all kept.
    The keep weight is (keep samples in the split) / (keep samples evaluated); 1.0 when nothing is
    thinned, and 1.0 (with the keep class simply absent) when no keep sample survives the thinning.
    """
    if stride < 1:
        raise ValueError(f"stride must be ≥ 1, got {stride}")
    indices = dataset.split_indices(split)
    if stride == 1:
        return indices, 1.0
    cls = np.asarray(dataset.samples["cls"])[indices]
    frame = np.asarray(dataset.sample_keys(indices)["frame"]).astype(np.int64)
    is_keep = cls == KEEP
    chosen = ~is_keep | (frame % stride == 0)
    kept = int((is_keep & chosen).sum())
    weight = float(is_keep.sum()) / kept if kept else 1.0
    return indices[chosen], weight


def vehicle_ids(dataset, indices: np.ndarray) -> np.ndarray:
    """(n,) int64 id of each sample's vehicle (``data.dataset.vehicle_keys``): stable across evaluations."""
    keys = dataset.sample_keys(np.asarray(indices, dtype=np.int64))
    return vehicle_keys(keys["recording"], keys["vehicle"])


def _zeros_int() -> np.ndarray:
    return np.zeros(len(CLASS_NAMES), np.int64)


@dataclass
class SampleErrors:
    """Per-sample squared errors of one evaluation, enough for cluster bootstraps and paired tests.

    ``index`` (n,) int64 sample indices into the dataset (ascending), ``cls`` (n,) int8 evaluation
    class, ``group`` (n,) int64 vehicle id (``vehicle_ids``), ``sq_err`` (n, 25) float32 ‖ŷ − y‖² in m²
    per future step with NaN where the step is masked, ``keep_weight`` the stratification weight of
    keep samples in "overall", ``n_split`` (4,) samples per class in the split. Optional, for models
    with maneuver recognition (all four or none): ``lat`` / ``lon`` (n,) int8 true labels,
    ``lat_prob`` / ``lon_prob`` (n, 3) float32 softmax probabilities of the heads. Optional (all four or
    none): ``sq_lat`` (n, 25) float32 the lateral part (Δx²) of ``sq_err``; ``lc_tau`` (n,) float32 seconds
    from t to the crossing of the vehicle's nearest lane change (positive: ahead; NaN: none within 5 s
    either way), ``lc_cls`` (n,) int8 its class (merge, left, right codes of ``CLASS_NAMES``; 0 none) and
    ``lc_event`` (n,) int64 its id (−1 none).
    """

    index: np.ndarray
    cls: np.ndarray
    group: np.ndarray
    sq_err: np.ndarray
    keep_weight: float = 1.0
    n_split: np.ndarray = field(default_factory=_zeros_int)
    lat: np.ndarray | None = None
    lon: np.ndarray | None = None
    lat_prob: np.ndarray | None = None
    lon_prob: np.ndarray | None = None
    sq_lat: np.ndarray | None = None
    lc_tau: np.ndarray | None = None
    lc_cls: np.ndarray | None = None
    lc_event: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.index = np.asarray(self.index, dtype=np.int64)
        self.cls = np.asarray(self.cls, dtype=np.int8)
        self.group = np.asarray(self.group, dtype=np.int64)
        self.sq_err = np.asarray(self.sq_err, dtype=np.float32).reshape(len(self.index), FUT_LEN)
        self.keep_weight = float(self.keep_weight)
        self.n_split = np.asarray(self.n_split, dtype=np.int64).reshape(len(CLASS_NAMES))
        n = len(self.index)
        if not (len(self.cls) == len(self.group) == n):
            raise ValueError(f"SampleErrors: index, cls and group lengths differ "
                             f"({n}, {len(self.cls)}, {len(self.group)})")
        if not (np.isfinite(self.keep_weight) and self.keep_weight > 0):
            raise ValueError(f"SampleErrors: keep weight must be finite and > 0, got {self.keep_weight}")
        self._check_maneuvers()
        self._check_phases()

    def _check_phases(self) -> None:
        """Coerce the optional lane-change fields; ``ValueError`` unless all four or none, of matching shape."""
        present = [getattr(self, k) is not None for k in PHASE_FIELDS]
        if not any(present):
            return
        if not all(present):
            raise ValueError("SampleErrors: the lane-change fields come together; missing "
                             + ", ".join(k for k, p in zip(PHASE_FIELDS, present) if not p))
        n = len(self.index)
        self.sq_lat = np.asarray(self.sq_lat, dtype=np.float32).reshape(n, FUT_LEN)
        for key, dtype in (("lc_tau", np.float32), ("lc_cls", np.int8), ("lc_event", np.int64)):
            value = np.asarray(getattr(self, key), dtype=dtype).reshape(-1)
            if len(value) != n:
                raise ValueError(f"SampleErrors: {key} must be ({n},), got {value.shape}")
            setattr(self, key, value)

    @property
    def has_phases(self) -> bool:
        """True when the lateral errors and the lane-change times are held."""
        return self.sq_lat is not None

    def _check_maneuvers(self) -> None:
        """Coerce the optional maneuver arrays; ``ValueError`` unless all four or none, of matching shape."""
        present = [getattr(self, k) is not None for k in MANEUVER_FIELDS]
        if not any(present):
            return
        if not all(present):
            missing = [k for k, p in zip(MANEUVER_FIELDS, present) if not p]
            raise ValueError(f"SampleErrors: maneuver fields come together; missing {', '.join(missing)}")
        n = len(self.index)
        for key, names in (("lat", LAT_NAMES), ("lon", LON_NAMES)):
            labels = np.asarray(getattr(self, key), dtype=np.int8).reshape(-1)
            prob = np.asarray(getattr(self, f"{key}_prob"), dtype=np.float32)
            if len(labels) != n or prob.shape != (n, len(names)):
                raise ValueError(f"SampleErrors: {key} must be ({n},) and {key}_prob ({n}, {len(names)}), got "
                                 f"{labels.shape} and {prob.shape}")
            setattr(self, key, labels)
            setattr(self, f"{key}_prob", prob)

    @property
    def has_maneuvers(self) -> bool:
        """True when the maneuver heads' probabilities and the true labels are held."""
        return self.lat_prob is not None

    def __len__(self) -> int:
        return len(self.index)

    def rows(self, subset: str) -> np.ndarray:
        """(n,) bool: the samples of ``subset`` ("overall" or a class name)."""
        if subset == "overall":
            return np.ones(len(self), dtype=bool)
        if subset not in CLASS_NAMES:
            raise ValueError(f"unknown subset {subset!r}; valid: {', '.join(SUBSETS)}")
        return self.cls == CLASS_NAMES.index(subset)

    def weights(self, subset: str) -> np.ndarray:
        """(n,) float64 sample weights: the keep weight for keep samples in "overall", else 1."""
        w = np.ones(len(self))
        if subset == "overall":
            w[self.cls == KEEP] = self.keep_weight
        return w

    def vehicles(self, subset: str = "overall") -> int:
        """Distinct vehicles with at least one sample in ``subset``."""
        return int(len(np.unique(self.group[self.rows(subset)])))

    def same_samples(self, other: "SampleErrors") -> bool:
        """True when both were evaluated on the same samples (indices, classes, vehicles, keep weight)."""
        return (np.array_equal(self.index, other.index) and np.array_equal(self.cls, other.cls)
                and np.array_equal(self.group, other.group) and self.keep_weight == other.keep_weight)

    def sorted(self) -> "SampleErrors":
        """The same errors ordered by sample index (a no-op for ``evaluate_model``'s output)."""
        if len(self) < 2 or np.all(self.index[1:] >= self.index[:-1]):
            return self
        order = np.argsort(self.index, kind="stable")
        return SampleErrors(self.index[order], self.cls[order], self.group[order], self.sq_err[order],
                            self.keep_weight, self.n_split, **self._maneuver_arrays(order))

    def _maneuver_arrays(self, order: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """The optional fields that are present (reordered by ``order``): {} without them."""
        fields = (MANEUVER_FIELDS if self.has_maneuvers else ()) + (PHASE_FIELDS if self.has_phases else ())
        return {k: getattr(self, k) if order is None else getattr(self, k)[order] for k in fields}

    def save(self, path: str | Path) -> Path:
        """Write a compressed ``.npz`` (plain arrays, no pickles), atomically; returns the path."""
        arrays: dict[str, Any] = {"index": self.index, "cls": self.cls, "group": self.group, "sq_err": self.sq_err,
                                  "keep_weight": np.array(self.keep_weight), "n_split": self.n_split,
                                  **self._maneuver_arrays()}
        return write_format_npz(path, arrays, FORMAT, FORMAT_VERSION)

    @classmethod
    def load(cls, path: str | Path) -> "SampleErrors":
        """Read what ``save`` wrote (``allow_pickle=False``); a clear error for any other file."""
        path = Path(path)
        arrays = read_format_npz(path, FORMAT, FORMAT_VERSION, "sample-errors")
        optional: dict[str, Any] = {k: arrays[k] for k in MANEUVER_FIELDS + PHASE_FIELDS if k in arrays}
        try:
            return cls(arrays["index"], arrays["cls"], arrays["group"], arrays["sq_err"],
                       float(arrays["keep_weight"]), arrays["n_split"], **optional)
        except KeyError as exc:
            raise ValueError(f"{path}: sample-errors file lacks {exc}") from None
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None
