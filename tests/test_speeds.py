"""Where a row's speed comes from (data/speeds.py): the jitter test, the causal fit of the positions,
and what ``prepare`` stores — the recorded column bit for bit when it is a measurement, the fit where
it is a difference of noisy positions (Deo's .mat), and a Deo file with noisy positions read without
losing rows."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.io

import scenes
from trajpool.constants import FT
from trajpool.data.build import PrepareConfig
from trajpool.data.dataset import Dataset
from trajpool.data.labels import track_index
from trajpool.data.readers import read_tracks
from trajpool.data.readers.deo_mat import _backward_derivative
from trajpool.data.speeds import JITTER_LIMIT, causal_speed, resolve_speed_sources, row_speeds, speed_jitter


def index(vehicle, frame=None, recording=None):
    vehicle = np.asarray(vehicle)
    frame = np.arange(len(vehicle)) if frame is None else np.asarray(frame)
    recording = np.zeros(len(vehicle), np.int32) if recording is None else np.asarray(recording)
    return track_index(recording, vehicle, frame)


def test_jitter_is_the_robust_spread_of_second_differences_within_tracks_per_recording():
    # track 1: speeds 0, 1, 4, 9, 16 → second differences 2, 2, 2; track 2 (other recording): constant
    speed = np.array([0, 1, 4, 9, 16, 5, 5, 5, 5], dtype=np.float64)
    veh = np.array([1] * 5 + [2] * 4)
    rec = np.array([0] * 5 + [1] * 4)
    idx = index(veh, np.r_[np.arange(5), np.arange(4)], rec)
    got = speed_jitter(speed, idx, rec, 3)
    assert got[0] == pytest.approx(1.4826 * 2) and got[1] == 0.0 and np.isnan(got[2])  # no rows: NaN
    # a triple that spans two tracks is not a second difference: one track 0 0 0 | 100 100 100
    idx2 = index([1, 1, 1, 2, 2, 2], [1, 2, 3, 1, 2, 3])
    assert speed_jitter(np.array([0, 0, 0, 100, 100, 100.0]), idx2, np.zeros(6, int), 1)[0] == 0.0
    # recordings need not come in order: each gets its own rows' spread
    got = speed_jitter(np.array([0, 1, 4, 5, 5, 5.0]), idx2, np.array([1, 1, 1, 0, 0, 0]), 2)
    assert got[0] == 0.0 and got[1] == pytest.approx(1.4826 * 2)


def test_causal_fit_is_exact_on_quadratic_motion_and_looks_back_only():
    t = np.arange(60) / 10.0
    y = 3.0 + 20.0 * t - 0.8 * t ** 2  # braking from 20 m/s at 1.6 m/s²
    idx = index(np.ones(60, int))
    v = causal_speed(y, idx)
    truth = 20.0 - 1.6 * t
    np.testing.assert_allclose(v[3:], truth[3:], atol=1e-6)  # a quadratic once 4 rows are there
    assert abs(v[1] - truth[1]) < 0.1 and abs(v[0] - truth[0]) < 0.1  # a line / the forward difference
    # causal: changing the positions after row r changes no speed at or before r
    y2 = y.copy()
    y2[31:] += np.random.default_rng(0).normal(0, 5, 29)
    np.testing.assert_array_equal(causal_speed(y2, idx)[:31], v[:31])
    # tracks are kept apart: a second vehicle's rows never enter the first's fit
    both = index(np.r_[np.ones(60, int), np.full(60, 2)])
    v2 = causal_speed(np.r_[y, y + 1000.0], both)
    np.testing.assert_allclose(v2[:60], v, atol=1e-9)
    np.testing.assert_allclose(v2[60:], v, atol=1e-6)


def test_causal_fit_rejects_position_noise_that_a_difference_amplifies():
    rng = np.random.default_rng(1)
    n, sigma = 20_000, 0.15
    y = 15.0 * np.arange(n) / 10.0 + rng.normal(0, sigma, n)
    idx = index(np.ones(n, int))
    diff = np.diff(y) * 10.0
    err_fit = causal_speed(y, idx)[20:] - 15.0
    assert np.std(diff) == pytest.approx(np.sqrt(2) * sigma * 10, rel=0.05)  # 2.1 m/s
    assert np.sqrt(np.mean(err_fit ** 2)) < 0.25 and abs(err_fit.mean()) < 0.01
    assert causal_speed(y[::-1].copy(), idx).min() >= 0  # moving backwards: a speed is a magnitude


def test_sources_resolve_per_recording():
    assert resolve_speed_sources("auto", np.array([0.09, 6.7, np.nan, JITTER_LIMIT])) == [
        "recorded", "positions", "recorded", "recorded"]
    assert resolve_speed_sources("positions", np.array([0.0, 1.0])) == ["positions", "positions"]
    assert resolve_speed_sources("recorded", np.array([9.0])) == ["recorded"]
    with pytest.raises(ValueError, match="speed_source"):
        resolve_speed_sources("kalman", np.array([0.0]))
    speed = np.arange(5, dtype=np.float32)
    idx = index(np.ones(5, int))
    assert row_speeds(speed, np.zeros(5), idx, np.zeros(5, int), ["recorded"]) is speed  # untouched


def noisy_speed_table(sigma: float = 0.15, seed: int = 0):
    """The neighbour scene with noisy positions and, as Deo's files give it, speed = their 1-frame difference."""
    cols = scenes.neighbour_scene().columns()
    clean = scenes.to_table(cols)
    rng = np.random.default_rng(seed)
    noisy = dict(cols, Local_X=cols["Local_X"] + rng.normal(0, sigma / FT, len(cols["Local_X"])),
                 Local_Y=cols["Local_Y"] + rng.normal(0, sigma / FT, len(cols["Local_Y"])))
    table = scenes.to_table(noisy)
    start = np.arange(len(table)) == track_index(table.recording, table.vehicle, table.frame).row_start
    speed = np.maximum(_backward_derivative(table.y, table.frame, start), 0.0)  # as the Deo reader gives it
    return clean, dataclasses.replace(table, speed=speed)


def test_prepare_keeps_a_measured_speed_and_fits_a_differenced_one():
    clean, noisy = noisy_speed_table()
    ds_clean = Dataset.from_tracks(clean)
    np.testing.assert_array_equal(ds_clean.tracks["speed"], clean.speed.astype(np.float32))  # bit for bit
    meta = ds_clean.summary()["speed_source"]
    assert meta["requested"] == "auto" and meta["used"] == "recorded"
    assert meta["recordings"][0]["jitter"] < JITTER_LIMIT

    ds = Dataset.from_tracks(noisy)
    meta = ds.summary()["speed_source"]
    assert meta["used"] == "positions" and meta["recordings"][0]["jitter"] > 10 * JITTER_LIMIT
    truth = clean.speed.astype(np.float64)
    pos = np.arange(len(truth)) - track_index(clean.recording, clean.vehicle, clean.frame).row_start
    late = pos >= 20
    err_fit = ds.tracks["speed"][late] - truth[late]
    err_diff = noisy.speed[late] - truth[late]
    assert np.sqrt(np.mean(err_fit ** 2)) < 0.3 < 1.5 < np.sqrt(np.mean(err_diff ** 2))
    kept = Dataset.from_tracks(noisy, PrepareConfig(speed_source="recorded"))
    np.testing.assert_array_equal(kept.tracks["speed"], noisy.speed.astype(np.float32))
    assert kept.summary()["speed_source"]["used"] == "recorded"
    forced = Dataset.from_tracks(clean, PrepareConfig(speed_source="positions"))
    assert forced.summary()["speed_source"]["used"] == "positions"
    assert not np.array_equal(forced.tracks["speed"], ds_clean.tracks["speed"])
    with pytest.raises(ValueError, match="speed_source"):
        Dataset.from_tracks(clean, PrepareConfig(speed_source="kalman"))  # type: ignore[arg-type]


def test_deo_file_with_noisy_positions_keeps_its_rows_and_gets_fitted_speeds(tmp_path):
    """Deo's layout has no speed: a 1-frame difference of noisy positions is negative at rest and its
    difference is an 'absurd' acceleration; neither may drop rows, and prepare fits the speed."""
    rng = np.random.default_rng(3)
    n_veh, n_frames = 6, 120
    tracks = np.empty((1, n_veh), dtype=object)
    rows = []
    truth = []
    for v in range(1, n_veh + 1):
        f = np.arange(1, n_frames + 1, dtype=float)
        speed_ft = 0.0 if v == 1 else 10.0 * v  # vehicle 1 stands still
        y = 50.0 * v + speed_ft * f / 10.0 + rng.normal(0, 0.5, n_frames)  # 0.5 ft ≈ 15 cm of noise
        x = 12.0 * (v % 3) + 6 + rng.normal(0, 0.5, n_frames)
        tracks[0, v - 1] = np.vstack([f, x, y])
        truth.append(np.full(n_frames, speed_ft * FT))
        for k in range(30, n_frames):
            rows.append([1, v, f[k], x[k], y[k], 1 + v % 3, 1, 1] + [0.0] * 39)
    path = tmp_path / "TestSet.mat"
    scipy.io.savemat(path, {"traj": np.array(rows, dtype=float), "tracks": tracks})
    table = read_tracks(path)
    assert len(table) == n_veh * n_frames  # no row dropped as negative speed or absurd acceleration
    assert table.speed.min() >= 0
    ds = Dataset.from_tracks(table)
    assert ds.summary()["speed_source"]["used"] == "positions"
    assert np.array_equal(table.vehicle, np.repeat(np.arange(1, n_veh + 1), n_frames))  # rows in the order made
    late = table.frame >= 25
    err = ds.tracks["speed"][late] - np.concatenate(truth)[late]
    assert np.sqrt(np.mean(err ** 2)) < 0.3


def test_noisy_recording_script_adds_position_noise_and_differences_the_speed(tmp_path, load_script):
    mod = load_script("noisy_recording")
    src = scenes.neighbour_scene().write(tmp_path / "scene.txt")
    clean = read_tracks(src)
    kept = read_tracks(mod.main([str(src), str(tmp_path / "kept" / "scene.txt"), "--sigma", "0.2"]))
    diff = read_tracks(mod.main([str(src), str(tmp_path / "diff" / "scene.txt"), "--sigma", "0.2",
                                 "--speed", "differenced"]))
    assert len(kept) == len(clean) == len(diff)
    for axis in ("x", "y"):
        assert np.std(getattr(kept, axis) - getattr(clean, axis)) == pytest.approx(0.2, rel=0.1)
    np.testing.assert_allclose(kept.speed, clean.speed, atol=1e-3)  # kept (to the 3 decimals of the text)
    assert np.sqrt(np.mean((diff.speed - clean.speed) ** 2)) > 1.5  # ≈ √2 σ / 0.1 s
    assert Dataset.from_tracks(diff).summary()["speed_source"]["used"] == "positions"
    assert Dataset.from_tracks(kept).summary()["speed_source"]["used"] == "recorded"
