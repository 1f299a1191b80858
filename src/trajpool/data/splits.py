"""Train/val/test splits of samples (SPEC §3). Split codes: 0 train, 1 val, 2 test.

- ``vehicle`` (default, Deo & Trivedi's protocol): within each recording, vehicle ids up to
  round(0.7·max id) train, up to round(0.8·max id) val, the rest test (MATLAB round: half up). NGSIM
  ids grow with entry time, so the test vehicles are the last to enter. No vehicle is in two splits.
- ``random_vehicle``: the (recording, vehicle) pairs shuffled with ``seed``, 72/10/18 of them.
- ``random_sample``: the samples shuffled with ``seed``, 72/10/18 — the paper's protocol, which puts
  the same vehicle (a few frames apart) in train and test: flagged *leaky* in the dataset metadata.
- ``highd``: the split of the most quoted highD results (PiP's port of Deo's preprocessing, see
  ``readers.highd.highd_split``): per recording-direction, the vehicle ids *sorted*, the ones up to the
  id at position round(0.7·n) train, up to round(0.8·n) val, the rest test.
- ``test``: every sample in test: a dataset that is only evaluated on, never trained on (the
  cross-scene sets of ``trajpool benchmark --test-data``).
"""

from __future__ import annotations

import numpy as np

SPLIT_NAMES = ("train", "val", "test")
SPLIT_METHODS = ("vehicle", "random_vehicle", "random_sample", "highd", "test")
RANDOM_FRACTIONS = (0.72, 0.10, 0.18)


def split_code(name: str) -> int:
    try:
        return SPLIT_NAMES.index(name)
    except ValueError:
        raise ValueError(f"unknown split {name!r}; valid: {', '.join(SPLIT_NAMES)}") from None


def _matlab_round(v: np.ndarray) -> np.ndarray:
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


def assign_splits(sample_recording: np.ndarray, sample_vehicle: np.ndarray, method: str = "vehicle",
                  seed: int = 0, max_vehicle_id: np.ndarray | None = None,
                  pool: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, bool]:
    """Split code (S,) int8 per sample and whether the split is leaky.

    ``max_vehicle_id`` (R,) is the largest vehicle id of each recording (over all its rows, as in
    Deo's code); by default the largest id among the samples of the recording. ``pool``
    (recording, vehicle) of every table row: the ids the ``highd`` cut is taken over.
    """
    rec = np.asarray(sample_recording, dtype=np.int64)
    veh = np.asarray(sample_vehicle, dtype=np.int64)
    n = len(rec)
    if method == "vehicle":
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
    if method == "test":
        return np.full(n, 2, dtype=np.int8), False
    rng = np.random.default_rng(seed)
    if method == "random_vehicle":
        if n == 0:
            return np.zeros(0, dtype=np.int8), False
        vmin = int(veh.min())
        key = rec * (int(veh.max()) - vmin + 1) + (veh - vmin)  # one int per (recording, vehicle)
        pairs, inverse = np.unique(key, return_inverse=True)
        return _random_codes(len(pairs), rng)[inverse.reshape(-1)], False
    if method == "highd":
        from trajpool.data.readers.highd import highd_split

        return highd_split(rec, veh, pool=pool), False
    if method == "random_sample":
        return _random_codes(n, rng), True
    raise ValueError(f"unknown split method {method!r}; valid: {', '.join(SPLIT_METHODS)}")
