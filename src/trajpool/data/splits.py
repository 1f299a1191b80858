"""Train/val/test splits of samples (docs/reference.md §3). Split codes: 0 train, 1 val, 2 test.

Every split method lives here, registered by name in ``SPLITS`` (the ``split=`` option of
``prepare``); ``assign_splits`` looks the method up, so adding one is one decorated function.

- ``vehicle`` (default, Deo & Trivedi's protocol): within each recording, vehicle ids up to
  round(0.7·max id) train, up to round(0.8·max id) val, the rest test (MATLAB round: half up). NGSIM
  ids grow with entry time, so the test vehicles are the last to enter. No vehicle is in two splits.
- ``random_vehicle``: the (recording, vehicle) pairs shuffled with ``seed``, 72/10/18 of them.
- ``random_sample``: the samples shuffled with ``seed``, 72/10/18 — the paper's protocol, which puts
  the same vehicle (a few frames apart) in train and test: flagged *leaky* in the dataset metadata.
- ``highd``: the split of the most quoted highD results (PiP's port of Deo's preprocessing, see
  ``highd_split`` below): per recording-direction, the vehicle ids *sorted*, the ones up to the
  id at position round(0.7·n) train, up to round(0.8·n) val, the rest test.
- ``test``: every sample in test: a dataset that is only evaluated on, never trained on (the
  cross-scene sets of ``trajpool benchmark --test-data``); but when no lane map is given with it
  (``PrepareConfig.lane_map``), ``TEST_MAP_SHARE`` of its vehicles, drawn at random, are kept in the
  training split as the disjoint part its lane map is made from (``data/lanes.py``), never evaluated.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from trajpool.data.tracks import RecordingInfo
from trajpool.registry import Registry

SPLIT_NAMES = ("train", "val", "test")
RANDOM_FRACTIONS = (0.72, 0.10, 0.18)

# A split method: (sample recording (S,), sample vehicle (S,), *, seed, max_vehicle_id, pool)
# → (split code (S,) int8, leaky); the keyword arguments are those of ``assign_splits``.
SplitMethod = Callable[..., tuple[np.ndarray, bool]]
SPLITS: Registry[SplitMethod] = Registry("split method")


def split_code(name: str) -> int:
    try:
        return SPLIT_NAMES.index(name)
    except ValueError:
        raise ValueError(f"unknown split {name!r}; valid: {', '.join(SPLIT_NAMES)}") from None


def _matlab_round(v: np.ndarray | float) -> np.ndarray:
    return np.floor(np.asarray(v, dtype=np.float64) + 0.5)


def _random_codes(n: int, rng: np.random.Generator) -> np.ndarray:
    """Codes for n shuffled items: the first 72 % train, the next 10 % val, the rest test."""
    n_train = int(round(RANDOM_FRACTIONS[0] * n))
    n_val = int(round(RANDOM_FRACTIONS[1] * n))
    codes = np.full(n, 2, dtype=np.int8)
    order = rng.permutation(n)
    codes[order[:n_train]] = 0
    codes[order[n_train:n_train + n_val]] = 1
    return codes


@SPLITS.register("vehicle")
def _by_vehicle_id(rec: np.ndarray, veh: np.ndarray, *, max_vehicle_id: np.ndarray | None = None,
                   **_: object) -> tuple[np.ndarray, bool]:
    n = len(rec)
    if n == 0:
        return np.zeros(0, dtype=np.int8), False
    if max_vehicle_id is None:
        max_vehicle_id = np.full(int(rec.max()) + 1, np.iinfo(np.int64).min, dtype=np.int64)
        np.maximum.at(max_vehicle_id, rec, veh)
    mx = np.asarray(max_vehicle_id, dtype=np.float64)[rec]
    ul1, ul2 = _matlab_round(0.7 * mx), _matlab_round(0.8 * mx)
    codes = np.full(n, 2, dtype=np.int8)
    codes[veh <= ul2] = 1
    codes[veh <= ul1] = 0
    return codes, False


TEST_MAP_SHARE = 0.2  # of an evaluation-only set's vehicles, for its own lane map when none is given


@SPLITS.register("test")
def _all_test(rec: np.ndarray, veh: np.ndarray, *, seed: int = 0, map_share: float = 0.0,
              **_: object) -> tuple[np.ndarray, bool]:
    codes = np.full(len(rec), 2, dtype=np.int8)
    if map_share > 0 and len(rec):
        vmin = int(veh.min())
        pairs, inverse = np.unique(rec * (int(veh.max()) - vmin + 1) + (veh - vmin), return_inverse=True)
        chosen = np.random.default_rng([seed, 7]).permutation(len(pairs))[:int(round(map_share * len(pairs)))]
        mapped = np.zeros(len(pairs), dtype=bool)
        mapped[chosen] = True
        codes[mapped[inverse.reshape(-1)]] = 0
    return codes, False


@SPLITS.register("random_vehicle")
def _random_vehicle(rec: np.ndarray, veh: np.ndarray, *, seed: int = 0, **_: object) -> tuple[np.ndarray, bool]:
    if len(rec) == 0:
        return np.zeros(0, dtype=np.int8), False
    vmin = int(veh.min())
    key = rec * (int(veh.max()) - vmin + 1) + (veh - vmin)  # one int per (recording, vehicle)
    pairs, inverse = np.unique(key, return_inverse=True)
    return _random_codes(len(pairs), np.random.default_rng(seed))[inverse.reshape(-1)], False


@SPLITS.register("random_sample")
def _random_sample(rec: np.ndarray, veh: np.ndarray, *, seed: int = 0, **_: object) -> tuple[np.ndarray, bool]:
    return _random_codes(len(rec), np.random.default_rng(seed)), True


@SPLITS.register("highd")
def _highd(rec: np.ndarray, veh: np.ndarray, *, pool: tuple[np.ndarray, np.ndarray] | None = None,
           **_: object) -> tuple[np.ndarray, bool]:
    return highd_split(rec, veh, pool=pool), False


def assign_splits(sample_recording: np.ndarray, sample_vehicle: np.ndarray, method: str = "vehicle",
                  seed: int = 0, max_vehicle_id: np.ndarray | None = None,
                  pool: tuple[np.ndarray, np.ndarray] | None = None, map_share: float = 0.0
                  ) -> tuple[np.ndarray, bool]:
    """Split code (S,) int8 per sample and whether the split is leaky, by the method ``SPLITS`` names.

    ``max_vehicle_id`` (R,) is the largest vehicle id of each recording (over all its rows, as in
    Deo's code); by default the largest id among the samples of the recording. ``pool``
    (recording, vehicle) of every table row: the ids the ``highd`` cut is taken over. ``map_share``:
    the ``test`` method's share of vehicles kept for the lane map.
    """
    if method not in SPLITS:
        raise ValueError(f"unknown split method {method!r}; valid: {', '.join(SPLITS.names())}")
    rec = np.asarray(sample_recording, dtype=np.int64)
    veh = np.asarray(sample_vehicle, dtype=np.int64)
    return SPLITS.get(method)(rec, veh, seed=seed, max_vehicle_id=max_vehicle_id, pool=pool, map_share=map_share)


# ---- the highD split -----------------------------------------------------------------------------

def _cut(ids: np.ndarray, values: np.ndarray) -> np.ndarray:
    """0/1/2 for ``values`` by the 0.7/0.8 cut over the sorted unique ``ids`` (MATLAB index rule)."""
    uniq = np.unique(ids)
    if len(uniq) == 0:
        return np.full(len(values), 2, dtype=np.int8)
    u1 = uniq[max(int(_matlab_round(0.7 * len(uniq))), 1) - 1]
    u2 = uniq[max(int(_matlab_round(0.8 * len(uniq))), 1) - 1]
    return np.where(values <= u1, 0, np.where(values <= u2, 1, 2)).astype(np.int8)


def highd_split(recording: np.ndarray, vehicle: np.ndarray, recordings: list[RecordingInfo] | None = None,
                scheme: str = "vehicle", pool: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Split code per sample (0 train, 1 val, 2 test) by the split used for published highD results.

    ``scheme="vehicle"`` (default): the highD port of Deo & Trivedi's preprocessing used by PiP
    (Song et al., ECCV 2020, ``preprocess_highD.m``) and reused by later highD benchmarks: each
    driving direction of each recording (120 "datasets" for the 60 recordings) is split by vehicle
    id: with its ids sorted, u1 = the id at (1-based) position round(0.7·n) and u2 the id at
    round(0.8·n); ids ≤ u1 train, ≤ u2 val, the rest test (MATLAB rounding, half away from zero).
    The cut is over every vehicle of the direction (as PiP's, before samples are filtered): pass
    ``pool`` = (recording, vehicle) of all table rows; by default the samples' own ids.
    ``scheme="recording"``: whole highD recordings (both directions together, so no scene is shared
    between splits) by recording number, the same cut over the sorted recording numbers: an option
    for generalisation to unseen recordings, not the literature's protocol (needs ``recordings``).
    ``recording`` (N,) indices into ``recordings``; ``vehicle`` (N,) vehicle ids.
    """
    recording = np.asarray(recording, dtype=np.int64)
    vehicle = np.asarray(vehicle, dtype=np.int64)
    out = np.zeros(len(vehicle), dtype=np.int8)
    if scheme == "vehicle":
        pool_rec, pool_veh = (recording, vehicle) if pool is None else (np.asarray(pool[0]), np.asarray(pool[1]))
        for r in np.unique(recording):  # one iteration per recording-direction (≤ 120), not per sample
            sel = recording == r
            ids = pool_veh[pool_rec == r]
            out[sel] = _cut(ids if len(ids) else vehicle[sel], vehicle[sel])
        return out
    if scheme == "recording":
        if recordings is None:
            raise ValueError("highd_split(scheme='recording') needs the recordings' metadata")
        number = np.array([int(info.extra.get("recording_id", i)) for i, info in enumerate(recordings)],
                          dtype=np.int64)
        if len(recording) == 0:
            return out
        return _cut(number[np.unique(recording)], number[recording])
    raise ValueError(f"unknown highD split scheme {scheme!r}; valid: vehicle, recording")
