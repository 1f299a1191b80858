"""Scene metrics: do a model's futures of the vehicles of one frame fit together (docs/reference.md §7)?

Every other metric scores each vehicle alone, so a model can place two vehicles in one spot and lose
nothing. A **scene** is a frame t ≡ 0 mod ``stride`` (default 50: every 5 s) of a recording with at least
two samples of the split that have the full 5 s of future; its vehicles are those samples (a vehicle
of another split, or one whose track ends within 5 s, is not in it). Only these samples are predicted,
so the pass costs a small share of an evaluation.

- **Joint modes.** Every model predicts each vehicle alone, so its joint distribution over a scene is
  the product of the vehicles' marginals: log P(m_1, …, m_N) = Σ_i log P_i(m_i). The K most probable
  joint modes come from an exact best-first search over the sorted per-vehicle log-probabilities
  (``k_best_joint_modes``: K pops of a heap, never the M^N combinations). K = 1 is each vehicle's most
  probable mode; a one-mode model (CV) has one joint mode, so its K = 9 values equal its K = 1 ones.
- **minSADE_K / minSFDE_K**: over the K joint modes, the minimum of the vehicles' ADE (mean displacement
  over the 25 future steps) averaged over the scene's vehicles, and separately of their FDE (at 5 s);
  the mean over scenes, in metres.
- **Overlap rate** of the most probable joint mode (K = 1) and, as a check of the boxes and of the data,
  of the recorded futures: each vehicle is its length × width box (the track's columns; where a row has
  none, Deo's 15 × 6 ft, which the Deo reader also fills in) behind its front-bumper position, along its
  motion (the direction from one future point to the next; the heading at t for the first step, and the
  last direction held while the vehicle moves less than ``MIN_STEP_M`` in a step). Two boxes overlap
  when their interiors intersect (separating-axis test; boxes that only touch do not). ``scenes``: the
  share of scenes with an overlapping pair at any step; ``pairs``: the share of *neighbouring* pairs
  (|Δx| ≤ d_lat and |Δy| ≤ d_lon at t, the dataset's distance neighbourhood, §3) that overlap at any step.
- **Intervals**: a 95 % percentile bootstrap over scenes (the scene is the unit: its vehicles' futures
  are what is judged together), on the stream ``SeedSequence([ci_seed, SCENE_STREAM])``, so every model
  on the same scenes is resampled alike; several training seeds of one variant are resampled at two
  levels, seeds then scenes, as ``evaluate.bootstrap`` does for the RMSE (``scene_summary``).

``SceneErrors`` holds the per-scene numbers the intervals need (saved beside an evaluation's sample
errors by the benchmark); ``collect`` takes what a scene pass keeps of each batch and
``scene_errors`` turns it into them.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence, Union

import numpy as np

from trajpool.constants import FT, FUT_FRAMES, FUT_LEN
from trajpool.data.dataset import vehicle_keys
from trajpool.data.readers.deo_mat import DEFAULT_LENGTH_FT, DEFAULT_WIDTH_FT
from trajpool.errors import TrajpoolError
from trajpool.evaluate.metrics import ade_fde, displacement, finite_or_none
from trajpool.evaluate.resampling import LEVEL, N_BOOT, percentile_interval, resample_counts, seed_draws, seed_mean
from trajpool.evaluate.samples import SUBSETS
from trajpool.io import read_format_npz, write_format_npz

SCENE_STRIDE = 50  # frames between scenes: every 5 s, so that a scene's futures do not overlap the next one's
JOINT_K = (1, 9)  # joint modes: the most probable one, and as many as a vehicle has modes
MIN_STEP_M = 0.1  # m per 0.2 s step (0.5 m/s, the causal heading's standing speed, §4): slower holds the heading
TOUCH_M = 1e-6  # boxes closer than this to merely touching are not called overlapping (rounding)
DEFAULT_LENGTH_M = DEFAULT_LENGTH_FT * FT  # where a row has no usable length / width (Deo's defaults)
DEFAULT_WIDTH_M = DEFAULT_WIDTH_FT * FT
# the scene distributions whose joint modes are scored: name → what it is (evaluate/consistency.py)
JOINTS = {"product": "product of each vehicle's marginal mode probabilities",
          "collision_free": "product of the marginals conditioned on no two vehicles' futures overlapping "
                            "(evaluate/consistency.py)"}
# (kept, origin, length, width, k) → (K', N) the K most probable joint modes of one scene
JointModes = Callable[[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, int], np.ndarray]
SCENE_STREAM = len(SUBSETS)  # the scene resamples' random stream, after the five subsets' (0–4)
SEED_GROUP = 3  # the seed level's stream (1, 2: the RMSE's paired comparisons)
RATES = ("scenes", "pairs", "recorded_scenes", "recorded_pairs")
FORMAT = "trajpool-scene-errors"
FORMAT_VERSION = 1


class NoScenes(TrajpoolError):
    """The split has no frame with two vehicles that have the full future: nothing to score together."""


# --- which samples form a scene ----------------------------------------------------------------------

@dataclass(frozen=True)
class SceneGroups:
    """The scenes of a split: ``index`` (n,) sample indices scene after scene (each scene's vehicles in
    ``vehicle_keys`` order, so a scene never depends on the order samples were stored in), ``start``
    (S + 1,) where each scene begins in it, and each scene's ``recording`` and ``frame`` (S,)."""

    index: np.ndarray
    start: np.ndarray
    recording: np.ndarray
    frame: np.ndarray
    stride: int
    split: str

    def __len__(self) -> int:
        return int(len(self.start) - 1)

    @property
    def sizes(self) -> np.ndarray:
        """(S,) vehicles per scene."""
        return np.diff(self.start)


def scene_groups(dataset, split: str = "test", stride: int = SCENE_STRIDE) -> SceneGroups:
    """The scenes of ``split`` at frames t ≡ 0 mod ``stride`` (module docstring); none is an empty result."""
    if stride < 1:
        raise ValueError(f"scene stride must be ≥ 1, got {stride}")
    idx = dataset.split_indices(split)
    idx = idx[np.asarray(dataset.samples["fut_frames"])[idx] >= FUT_FRAMES]  # the full 5 s of future
    keys = dataset.sample_keys(idx)
    frame = np.asarray(keys["frame"]).astype(np.int64)
    at = frame % stride == 0
    idx, frame = idx[at], frame[at]
    rec = np.asarray(keys["recording"]).astype(np.int64)[at]
    veh = vehicle_keys(rec, np.asarray(keys["vehicle"])[at])
    order = np.lexsort((veh, frame, rec))
    idx, rec, frame = idx[order], rec[order], frame[order]
    first = np.flatnonzero(np.r_[True, (rec[1:] != rec[:-1]) | (frame[1:] != frame[:-1])]) if len(idx) else \
        np.zeros(0, np.int64)
    ends = np.r_[first[1:], len(idx)].astype(np.int64)
    keep = ends - first >= 2
    pieces = [np.arange(a, b) for a, b in zip(first[keep], ends[keep])]
    rows = np.concatenate(pieces) if pieces else np.zeros(0, np.int64)
    start = np.r_[0, np.cumsum(ends[keep] - first[keep])].astype(np.int64)
    return SceneGroups(idx[rows], start, rec[first[keep]], frame[first[keep]], int(stride), split)


def require_scenes(groups: SceneGroups) -> SceneGroups:
    """``groups``, or ``NoScenes`` saying why there is nothing to score (and what would give scenes)."""
    if len(groups) == 0:
        raise NoScenes(f"the {groups.split} split has no scene: no frame t ≡ 0 mod {groups.stride} holds two or "
                       f"more of its samples with the full {FUT_FRAMES // 10} s of future; a smaller --scene-stride "
                       "or a split with more vehicles gives scenes")
    return groups


# --- joint modes -------------------------------------------------------------------------------------

def k_best_joint_modes(log_probs: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(K', N) mode of each vehicle and (K',) log P of the K' = min(k, M^N) most probable joint modes of
    (N, M) per-vehicle mode log-probabilities, most probable first (ties: the smaller tuple of
    per-vehicle ranks first).

    Exact best-first search: each vehicle's modes sorted by probability, a state is a tuple of ranks, and
    the children of a state raise one rank at or after its last raised one, so every tuple has exactly
    one parent, scores no higher than it, and the heap pops the tuples in order. K pops of at most N
    children each; the joint log-probability is ``math.fsum`` of the vehicles', exact whatever the order.
    """
    lp = np.asarray(log_probs, dtype=np.float64)
    if lp.ndim != 2 or lp.shape[0] < 1 or lp.shape[1] < 1:
        raise ValueError(f"log_probs must be (N ≥ 1 vehicles, M ≥ 1 modes), got {lp.shape}")
    if k < 1:
        raise ValueError(f"k must be ≥ 1, got {k}")
    n, m = lp.shape
    rank_to_mode = np.argsort(-lp, axis=1, kind="stable")  # (N, M): each vehicle's modes, most probable first
    ordered = np.take_along_axis(lp, rank_to_mode, axis=1).tolist()

    def score(ranks: tuple[int, ...]) -> float:
        return math.fsum(ordered[i][r] for i, r in enumerate(ranks))

    root = (0,) * n
    heap: list[tuple[float, tuple[int, ...], int]] = [(-score(root), root, 0)]
    modes: list[list[int]] = []
    joint: list[float] = []
    while heap and len(modes) < k:
        neg, ranks, last = heapq.heappop(heap)
        modes.append([int(rank_to_mode[i, r]) for i, r in enumerate(ranks)])
        joint.append(-neg)
        for j in range(last, n):
            if ranks[j] + 1 < m:
                child = ranks[:j] + (ranks[j] + 1,) + ranks[j + 1:]
                heapq.heappush(heap, (-score(child), child, j))
    return np.asarray(modes, dtype=np.int64).reshape(-1, n), np.asarray(joint, dtype=np.float64)


def min_scene_displacements(log_probs: np.ndarray, ade: np.ndarray, fde: np.ndarray,
                            ks: Sequence[int] = JOINT_K,
                            modes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(len(ks),) minSADE_K and minSFDE_K of one scene: over its K most probable joint modes (``modes``
    (K', N), most probable first, or the product's), the lowest mean over vehicles of ADE (N, M) and,
    separately, of FDE (N, M) of each vehicle's mode in it."""
    if modes is None:
        modes, _ = k_best_joint_modes(log_probs, max(ks))
    rows = np.arange(modes.shape[1])
    sade = np.asarray(ade, dtype=np.float64)[rows, modes].mean(1)  # (K',) per joint mode
    sfde = np.asarray(fde, dtype=np.float64)[rows, modes].mean(1)
    return (np.array([sade[:k].min() for k in ks]), np.array([sfde[:k].min() for k in ks]))


# --- boxes and overlaps ------------------------------------------------------------------------------

def step_headings(positions: np.ndarray, heading_t: np.ndarray, min_step: float = MIN_STEP_M) -> np.ndarray:
    """(…, T) heading (rad, §1) of each of T future positions (…, T, 2): the direction from the previous
    point, the heading at t (…,) for the first, held from the last moving step where a step is shorter
    than ``min_step`` m (a standing vehicle has no direction of motion)."""
    positions = np.asarray(positions, dtype=np.float64)
    step = np.diff(positions, axis=-2)  # (…, T − 1, 2)
    theta = np.concatenate((np.asarray(heading_t, dtype=np.float64)[..., None],
                            np.arctan2(step[..., 1], step[..., 0])), axis=-1)
    moving = np.concatenate((np.ones(theta.shape[:-1] + (1,), bool),
                             np.hypot(step[..., 0], step[..., 1]) >= min_step), axis=-1)
    last = np.maximum.accumulate(np.where(moving, np.arange(theta.shape[-1]), 0), axis=-1)
    return np.take_along_axis(theta, last, axis=-1)


def vehicle_boxes(front: np.ndarray, heading: np.ndarray, length: np.ndarray,
                  width: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centre (…, 2), unit length axis (…, 2), half extents (…, 2)) of the boxes of vehicles whose
    front-bumper centre (the trajpool position, §1) is ``front`` (…, 2), heading ``heading`` (…) and
    size ``length`` × ``width`` (broadcastable to …)."""
    axis = np.stack((np.cos(heading), np.sin(heading)), axis=-1)
    length = np.broadcast_to(np.asarray(length, dtype=np.float64), np.shape(heading))
    width = np.broadcast_to(np.asarray(width, dtype=np.float64), np.shape(heading))
    centre = np.asarray(front, dtype=np.float64) - 0.5 * length[..., None] * axis
    return centre, axis, np.stack((0.5 * length, 0.5 * width), axis=-1)


def boxes_overlap(centre_a: np.ndarray, axis_a: np.ndarray, half_a: np.ndarray, centre_b: np.ndarray,
                  axis_b: np.ndarray, half_b: np.ndarray, touch: float = TOUCH_M) -> np.ndarray:
    """(…,) bool: whether oriented boxes a and b (``vehicle_boxes``, broadcastable) overlap. Separating-axis
    test: two rectangles are apart exactly when their projections on one of their four edge directions
    are apart; projections closer than ``touch`` to touching count as apart."""
    def perp(u: np.ndarray) -> np.ndarray:
        return np.stack((-u[..., 1], u[..., 0]), axis=-1)

    def dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return (u * v).sum(-1)

    width_a, width_b = perp(axis_a), perp(axis_b)
    gap = np.asarray(centre_b, dtype=np.float64) - np.asarray(centre_a, dtype=np.float64)
    apart = np.zeros(np.broadcast_shapes(gap.shape, axis_a.shape, axis_b.shape)[:-1], dtype=bool)
    for normal in (axis_a, width_a, axis_b, width_b):
        reach_a = half_a[..., 0] * np.abs(dot(axis_a, normal)) + half_a[..., 1] * np.abs(dot(width_a, normal))
        reach_b = half_b[..., 0] * np.abs(dot(axis_b, normal)) + half_b[..., 1] * np.abs(dot(width_b, normal))
        apart |= np.abs(dot(gap, normal)) >= reach_a + reach_b - touch
    return ~apart


def pair_overlaps(front: np.ndarray, heading_t: np.ndarray, length: np.ndarray,
                  width: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(first (P,), second (P,), overlap (P,) bool) for every pair i < j of one scene's N vehicles whose
    future front positions are ``front`` (N, T, 2): whether their boxes overlap at any step. Only pairs
    whose bounding circles meet at a step get the separating-axis test."""
    first, second = np.triu_indices(len(front), 1)
    centre, axis, half = vehicle_boxes(front, step_headings(front, heading_t), np.asarray(length)[:, None],
                                       np.asarray(width)[:, None])
    radius = np.hypot(half[..., 0], half[..., 1])  # (N, T)
    near = np.linalg.norm(centre[first] - centre[second], axis=-1) < radius[first] + radius[second]
    p, s = np.nonzero(near)
    hit = boxes_overlap(centre[first[p], s], axis[first[p], s], half[first[p], s],
                        centre[second[p], s], axis[second[p], s], half[second[p], s])
    overlap = np.zeros(len(first), dtype=bool)
    overlap[p[hit]] = True
    return first, second, overlap


# --- per-scene numbers -------------------------------------------------------------------------------

def collect(pred, batch, modes: bool = False) -> dict[str, np.ndarray]:
    """What the scene pass keeps of one batch (a ``Prediction`` and its ``Batch``), as numpy: each sample's
    mode log-probabilities (B, M), ADE and FDE of each mode (B, M), most probable mode (B, 25, 2),
    recorded future (B, 25, 2), both relative to O, and heading at t (B,); with ``modes`` also every mode
    (B, M, 25, 2), which joint modes other than the product's need (``JointModes``)."""
    modes_xy, fut_xy = pred.mean_xy.float(), batch.fut_xy.float()
    ade, fde, _ = ade_fde(displacement(modes_xy, fut_xy.unsqueeze(1)), batch.fut_mask)
    out = {"log_weights": pred.log_weights.float(), "ade": ade, "fde": fde, "point": pred.point_xy.float(),
           "fut": fut_xy, "heading": batch.ego_heading.float()}
    if modes:
        out["modes"] = modes_xy
    return {k: v.detach().cpu().numpy().astype(np.float64) for k, v in out.items()}


def vehicle_sizes(length: np.ndarray, width: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lengths and widths (m) with Deo's defaults where a row has none (missing, zero or negative)."""
    length, width = np.asarray(length, dtype=np.float64), np.asarray(width, dtype=np.float64)
    return (np.where(np.isfinite(length) & (length > 0), length, DEFAULT_LENGTH_M),
            np.where(np.isfinite(width) & (width > 0), width, DEFAULT_WIDTH_M))


@dataclass
class SceneErrors:
    """Per-scene numbers of one evaluation, enough for the scene bootstrap and for combining seeds.

    Per scene (S,): ``recording``, ``frame``, ``vehicles``; ``sade`` / ``sfde`` (S, len(ks)) minSADE_K and
    minSFDE_K for each K of ``ks``; ``pairs`` and ``neighbour_pairs`` the vehicle pairs and those within
    the distance neighbourhood at t; ``overlap`` whether any pair's most probable futures overlap at a
    step, ``overlap_pairs`` how many neighbouring pairs do; ``recorded_overlap`` and
    ``recorded_overlap_pairs`` the same of the recorded futures. ``modes`` the model's modes per vehicle,
    ``d_lat`` / ``d_lon`` the neighbourhood (m); ``joint`` the scene distribution the joint modes are
    of (``JOINTS``).
    """

    recording: np.ndarray
    frame: np.ndarray
    vehicles: np.ndarray
    ks: np.ndarray
    sade: np.ndarray
    sfde: np.ndarray
    pairs: np.ndarray
    neighbour_pairs: np.ndarray
    overlap: np.ndarray
    overlap_pairs: np.ndarray
    recorded_overlap: np.ndarray
    recorded_overlap_pairs: np.ndarray
    stride: int = SCENE_STRIDE
    split: str = "test"
    modes: int = 1
    d_lat: float = math.nan
    d_lon: float = math.nan
    joint: str = "product"

    INT_FIELDS = ("recording", "frame", "vehicles", "ks", "pairs", "neighbour_pairs", "overlap_pairs",
                  "recorded_overlap_pairs")

    def __post_init__(self) -> None:
        for name in self.INT_FIELDS:
            setattr(self, name, np.asarray(getattr(self, name), dtype=np.int64).reshape(-1))
        n = len(self.recording)
        for name in ("sade", "sfde"):
            setattr(self, name, np.asarray(getattr(self, name), dtype=np.float64).reshape(n, len(self.ks)))
        for name in ("overlap", "recorded_overlap"):
            setattr(self, name, np.asarray(getattr(self, name), dtype=bool).reshape(-1))
        lengths = {name: len(getattr(self, name)) for name in ("frame", "vehicles", "pairs", "neighbour_pairs",
                                                                "overlap", "overlap_pairs", "recorded_overlap",
                                                                "recorded_overlap_pairs")}
        if any(v != n for v in lengths.values()):
            raise ValueError(f"SceneErrors: every per-scene array needs {n} entries, got {lengths}")
        self.stride, self.modes = int(self.stride), int(self.modes)
        self.d_lat, self.d_lon = float(self.d_lat), float(self.d_lon)

    def __len__(self) -> int:
        return int(len(self.recording))

    def same_scenes(self, other: "SceneErrors") -> bool:
        """True when both hold the same scenes (recording, frame, vehicles) and the same K."""
        return (np.array_equal(self.recording, other.recording) and np.array_equal(self.frame, other.frame)
                and np.array_equal(self.vehicles, other.vehicles) and np.array_equal(self.ks, other.ks))

    def ratio_parts(self) -> tuple[np.ndarray, np.ndarray]:
        """(numerators (S, C), denominators (S, C)) of every statistic as a ratio of sums over scenes, C =
        minSADE per K, minSFDE per K, then ``RATES``: a mean over scenes has denominator 1, a share of
        pairs the scene's neighbouring pairs. Any weighting of scenes w gives (w @ num) / (w @ den)."""
        ones = np.ones((len(self), 1))
        pairs = self.neighbour_pairs[:, None].astype(np.float64)
        num = np.concatenate((self.sade, self.sfde, self.overlap[:, None], self.overlap_pairs[:, None],
                              self.recorded_overlap[:, None], self.recorded_overlap_pairs[:, None]), axis=1)
        den = np.concatenate((np.ones_like(self.sade), np.ones_like(self.sfde), ones, pairs, ones, pairs), axis=1)
        return num.astype(np.float64), den

    def save(self, path: str | Path) -> Path:
        """Write a compressed ``.npz`` (plain arrays, no pickles), atomically; returns the path."""
        arrays: dict[str, Any] = {name: getattr(self, name) for name in (*self.INT_FIELDS, "sade", "sfde", "overlap",
                                                                          "recorded_overlap")}
        arrays.update(stride=np.array(self.stride), split=np.array(self.split), modes=np.array(self.modes),
                      d_lat=np.array(self.d_lat), d_lon=np.array(self.d_lon), joint=np.array(self.joint))
        return write_format_npz(path, arrays, FORMAT, FORMAT_VERSION)

    @classmethod
    def load(cls, path: str | Path) -> "SceneErrors":
        """Read what ``save`` wrote (``allow_pickle=False``); a clear error for any other file."""
        path = Path(path)
        arrays = read_format_npz(path, FORMAT, FORMAT_VERSION, "scene-errors")
        scalars: dict[str, Any] = {"stride": int(arrays["stride"]), "split": str(arrays["split"]),
                                   "modes": int(arrays["modes"]), "d_lat": float(arrays["d_lat"]),
                                   "d_lon": float(arrays["d_lon"]),
                                   "joint": str(arrays["joint"]) if "joint" in arrays else "product"}
        try:
            return cls(**{k: arrays[k] for k in (*cls.INT_FIELDS, "sade", "sfde", "overlap", "recorded_overlap")},
                       **scalars)
        except KeyError as exc:
            raise ValueError(f"{path}: scene-errors file lacks {exc}") from None


PER_SCENE = ("sade", "sfde", "pairs", "neighbour_pairs", "overlap", "overlap_pairs", "recorded_overlap",
             "recorded_overlap_pairs")


def scene_numbers(kept: dict[str, np.ndarray], origin: np.ndarray, length: np.ndarray, width: np.ndarray,
                  d_lat: float, d_lon: float, ks: Sequence[int] = JOINT_K,
                  joint_modes: JointModes | None = None) -> dict[str, Any]:
    """One scene's entries of ``SceneErrors`` (``PER_SCENE``) from its N vehicles' ``collect`` arrays
    ``kept``, their positions at t ``origin`` (N, 2) and sizes (N,): everything is relative to the
    vehicles' own positions or to each other's, so the numbers do not change when the scene is moved or its
    vehicles are listed in another order. ``joint_modes(kept, origin, length, width, k)`` gives the K most
    probable joint modes (K', N) of another scene distribution than the product of the marginals; the
    overlap rate is then that of its most probable one."""
    modes = joint_modes(kept, origin, length, width, max(ks)) if joint_modes is not None else None
    sade, sfde = min_scene_displacements(kept["log_weights"], kept["ade"], kept["fde"], ks, modes)
    if modes is not None:
        kept = {**kept, "point": kept["modes"][np.arange(len(origin)), modes[0]]}
    first, second = np.triu_indices(len(origin), 1)
    gap = np.abs(origin[first] - origin[second])
    neighbours = (gap[:, 0] <= d_lat) & (gap[:, 1] <= d_lon)
    out: dict[str, Any] = {"sade": sade, "sfde": sfde, "pairs": len(first), "neighbour_pairs": int(neighbours.sum())}
    for prefix, key in (("", "point"), ("recorded_", "fut")):
        _, _, overlap = pair_overlaps(origin[:, None, :] + kept[key], kept["heading"], length, width)
        out[f"{prefix}overlap"] = bool(overlap.any())
        out[f"{prefix}overlap_pairs"] = int((overlap & neighbours).sum())
    return out


def scene_errors(dataset, groups: SceneGroups, kept: dict[str, np.ndarray], ks: Sequence[int] = JOINT_K,
                 joint: str = "product", joint_modes: JointModes | None = None) -> SceneErrors:
    """The ``SceneErrors`` of ``groups`` from ``kept``, the ``collect`` arrays of its samples in
    ``groups.index`` order (concatenated over batches); ``joint`` names the scene distribution whose
    joint modes ``joint_modes`` gives (``scene_numbers``; None: the product of the marginals)."""
    rows = np.asarray(dataset.samples["row"])[groups.index]
    tracks = dataset.tracks
    origin = np.stack((np.asarray(tracks["x"])[rows], np.asarray(tracks["y"])[rows]), axis=-1).astype(np.float64)
    length, width = vehicle_sizes(np.asarray(tracks["length"])[rows], np.asarray(tracks["width"])[rows])
    d_lat, d_lon = float(dataset.config.d_lat), float(dataset.config.d_lon)
    scenes = [scene_numbers({key: v[a:b] for key, v in kept.items()}, origin[a:b], length[a:b], width[a:b],
                            d_lat, d_lon, ks, joint_modes) for a, b in zip(groups.start[:-1], groups.start[1:])]
    columns: dict[str, Any] = {key: [scene[key] for scene in scenes] for key in PER_SCENE}
    shape = (len(groups), len(ks))
    return SceneErrors(groups.recording, groups.frame, groups.sizes, np.asarray(ks),
                       **{**columns, "sade": np.asarray(columns["sade"]).reshape(shape),
                          "sfde": np.asarray(columns["sfde"]).reshape(shape)},
                       stride=groups.stride, split=groups.split, modes=int(kept["log_weights"].shape[1]),
                       d_lat=d_lat, d_lon=d_lon, joint=joint)


# --- intervals and the result object -----------------------------------------------------------------

Members = Union[SceneErrors, Sequence[SceneErrors]]


def _members(errors: Members) -> list[SceneErrors]:
    """One SceneErrors or several (training seeds of one variant) on the same scenes → a non-empty list."""
    members = [errors] if isinstance(errors, SceneErrors) else list(errors)
    if not members:
        raise ValueError("expected a SceneErrors or a non-empty list of them")
    for i, m in enumerate(members[1:], 1):
        if not members[0].same_scenes(m):
            raise ValueError(f"scene errors {i} were not evaluated on the same scenes as scene errors 0 "
                             f"({len(m)} vs {len(members[0])} scenes): evaluate every seed on the same dataset, "
                             "split and scene stride")
    return members


def scene_rng(seed: int) -> np.random.Generator:
    """The scene resamples' random stream: the same scenes are drawn for every model on the same scenes."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), SCENE_STREAM]))


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1), np.nan)


def resampled_statistics(errors: Members, n_boot: int = N_BOOT, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(point (C,), replicates (n_boot, C)) of the ``ratio_parts`` statistics: the mean over the members
    (training seeds) of each one's value on all scenes, and per replicate the mean over the drawn seeds of
    their values on the drawn scenes (two levels; one member: scenes only). Fewer than two scenes or no
    resamples: NaN replicates."""
    members = _members(errors)
    parts = [m.ratio_parts() for m in members]
    c = parts[0][0].shape[1]
    num = np.concatenate([p[0] for p in parts], axis=1)  # (S, k·C)
    den = np.concatenate([p[1] for p in parts], axis=1)
    point = _ratio(num.sum(0), den.sum(0)).reshape(len(members), c).mean(0)
    s = len(members[0])
    if n_boot <= 0 or s < 2:
        return point, np.full((max(n_boot, 0), c), np.nan)
    counts = resample_counts(s, n_boot, scene_rng(seed))  # (B, S)
    boot = _ratio(counts @ num, counts @ den).reshape(n_boot, len(members), c)
    return point, seed_mean(boot, seed_draws(len(members), n_boot, seed, "overall", group=SEED_GROUP))


def _interval(ci: np.ndarray) -> list[float] | None:
    lo, hi = (float(v) for v in ci)
    return [lo, hi] if np.isfinite(lo) and np.isfinite(hi) else None


def scene_summary(errors: Members, n_boot: int = N_BOOT, seed: int = 0, level: float = LEVEL) -> dict[str, Any]:
    """The ``scenes`` object of an evaluation (docs/reference.md §7; of several training seeds, their mean
    with two-level intervals): ``stride``, ``split``, ``n_scenes``, ``vehicles_per_scene`` {mean, max},
    ``K``, ``minSADE`` / ``minSFDE`` {"K": m} with ``_ci`` {"K": [lo, hi] | null}, ``overlap_rate``
    {scenes, pairs, recorded_scenes, recorded_pairs} with ``overlap_rate_ci``, the counts of pairs, the
    neighbourhood, the model's modes per vehicle and the bootstrap's method."""
    members = _members(errors)
    first = members[0]
    if len(first) == 0:
        raise NoScenes(f"no scene to summarise (the {first.split} split at stride {first.stride})")
    point, boot = resampled_statistics(members, n_boot, seed)
    ci = percentile_interval(boot, level)
    ci[~np.isfinite(point)] = np.nan
    ks = [int(k) for k in first.ks]
    nk = len(ks)
    values = [finite_or_none(float(v)) for v in point]
    spans = [_interval(row) for row in ci]
    out: dict[str, Any] = {
        "stride": first.stride, "split": first.split, "n_scenes": len(first),
        "vehicles_per_scene": {"mean": float(first.vehicles.mean()), "max": int(first.vehicles.max())},
        "K": ks, "modes": first.modes, "joint": JOINTS.get(first.joint, first.joint), "joint_name": first.joint,
        "minSADE": {str(k): values[i] for i, k in enumerate(ks)},
        "minSADE_ci": {str(k): spans[i] for i, k in enumerate(ks)},
        "minSFDE": {str(k): values[nk + i] for i, k in enumerate(ks)},
        "minSFDE_ci": {str(k): spans[nk + i] for i, k in enumerate(ks)},
        "overlap_rate": {name: values[2 * nk + i] for i, name in enumerate(RATES)},
        "overlap_rate_ci": {name: spans[2 * nk + i] for i, name in enumerate(RATES)},
        "pairs": int(first.pairs.sum()), "neighbour_pairs": int(first.neighbour_pairs.sum()),
        "neighbourhood": {"d_lat": finite_or_none(first.d_lat), "d_lon": finite_or_none(first.d_lon)},
        "bootstrap": {"resamples": int(n_boot), "seed": int(seed), "level": level, "unit": "scene",
                      "interval": "percentile",
                      "levels": ["training seeds", "scenes"] if len(members) > 1 else ["scenes"]},
    }
    if len(members) > 1:
        out["seeds"] = len(members)
    return out


def no_scene_summary(stride: int, split: str, reason: str) -> dict[str, Any]:
    """The ``scenes`` object of an evaluated set without any scene (the benchmark records it, so that a
    set too sparse for scenes is not evaluated again and again)."""
    return {"stride": int(stride), "split": split, "n_scenes": 0, "note": reason}


def join_batches(kept: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The ``collect`` arrays of consecutive batches joined (empty arrays when there were none)."""
    if not kept:
        return {"log_weights": np.zeros((0, 1)), "ade": np.zeros((0, 1)), "fde": np.zeros((0, 1)),
                "point": np.zeros((0, FUT_LEN, 2)), "fut": np.zeros((0, FUT_LEN, 2)), "heading": np.zeros(0)}
    return {key: np.concatenate([part[key] for part in kept]) for key in kept[0]}

