"""Grid cells and neighbour sets: hand-computed cases and a brute-force reference."""

import numpy as np
import pytest

import scenes
from trajpool.constants import FT
from trajpool.data import neighbours as nbm
from trajpool.data.dataset import Dataset
from trajpool.data.labels import track_index
from trajpool.data.tracks import RecordingInfo, TrackTable


def test_grid_cell_edges_round_half_up():
    lane = np.array([0, 0, -1, 1, 1, 1, 0, 0, -2])
    dy_ft = np.array([7.5, -7.5, 90.0, -90.0, -82.5, -82.6, 89.99, -89.99, 0.0])
    cells = nbm.grid_cell(lane, dy_ft * FT)
    # rows: 7, 6 (ego cell), out, out, 1, 0, 12, 0; lane −2 is outside the 3 columns
    assert cells.tolist() == [13 + 7, 13 + 6, -1, -1, 26 + 1, 26 + 0, 13 + 12, 13 + 0, -1]


@pytest.fixture(scope="module")
def scene_ds():
    return Dataset.from_tracks(scenes.to_table(scenes.neighbour_scene().columns()))


def entries(ds, vid, frame, neighbourhood):
    keys = ds.sample_keys()
    s = int(np.flatnonzero((keys["vehicle"] == vid) & (keys["frame"] == frame))[0])
    lo, hi = ds.neighbour_range(neighbourhood)
    sl = slice(int(lo[s]), int(hi[s]))
    vehicles = ds.tracks["vehicle"][ds.neighbours["row"][sl]]
    frames = ds.tracks["frame"][ds.neighbours["row"][sl]]
    assert np.all(frames == frame)  # neighbour rows are at t
    return dict(zip(vehicles.tolist(), ds.neighbours["cell"][sl].tolist()))


def test_grid_neighbours_of_the_ego(scene_ds):
    got = entries(scene_ds, 10, scenes.T_EGO, "grid")
    expected = {v: cell for v, (_, _, cell, _) in scenes.NEIGHBOURS.items() if cell is not None}
    assert got == expected


def test_distance_neighbours_of_the_ego(scene_ds):
    got = entries(scene_ds, 10, scenes.T_EGO, "distance")
    expected = {v for v, (_, _, _, dist) in scenes.NEIGHBOURS.items() if dist}
    assert set(got) == expected
    assert got[17] == -1 and got[12] == -1 and got[16] == 8  # 17 lost cell 8 to 16 (closer to its centre)


def test_late_entrant_is_a_neighbour_once_it_has_a_full_history(scene_ds):
    assert 20 not in entries(scene_ds, 10, scenes.T_EGO, "grid")
    later = entries(scene_ds, 10, 80, "grid")  # vehicle 20 entered at 41: 39 frames of history
    assert later[20] == 2 * 13 + 9  # Δy = 45 ft → row floor(135/15 + ½) = 9, right lane


def brute_force(table, cand, sample_rows, d_lat, d_lon):
    """Reference: per sample, loop over all rows (slow, obviously right)."""
    out = []
    for r in sample_rows:
        same = np.flatnonzero((table.recording == table.recording[r]) & (table.frame == table.frame[r]) & cand)
        grid, dist = {}, set()
        for n in same:
            if n == r:
                continue
            dx, dy = table.x[n] - table.x[r], table.y[n] - table.y[r]
            dl = int(table.lane[n]) - int(table.lane[r])
            if abs(dx) <= d_lat + 1e-6 and abs(dy) <= d_lon + 1e-6:
                dist.add(int(n))
            dy_ft = dy / FT
            if abs(dl) <= 1 and abs(dy_ft) < 90 - 1e-6:
                row = int(np.floor((dy_ft + 90) / 15 + 0.5 + 1e-6))
                cell = (dl + 1) * 13 + row
                if cell == 19:
                    continue
                off = abs(dy_ft - (row - 6) * 15)
                if cell not in grid or off < grid[cell][0]:
                    grid[cell] = (off, int(n))
        out.append(({c: n for c, (_, n) in grid.items()}, dist))
    return out


def random_table(seed, n_veh=40, n_frames=45, n_rec=2):
    rng = np.random.default_rng(seed)
    parts = []
    for rec in range(n_rec):
        for v in range(n_veh):
            f0 = int(rng.integers(0, 12))
            fr = np.arange(f0, f0 + n_frames)
            lane = np.full(len(fr), rng.integers(1, 5))
            x = (lane - 0.5) * 3.66 + rng.normal(0, 0.8)
            y = rng.uniform(0, 120) + rng.uniform(5, 10) * (fr - f0) / 10
            parts.append((np.full(len(fr), rec), np.full(len(fr), v + 1), fr, x, y, lane))
    rec, veh, fr, x, y, lane = (np.concatenate(c) for c in zip(*parts))
    n = len(fr)
    infos = [RecordingInfo(name=f"r{i}", source="random") for i in range(n_rec)]
    return TrackTable(recording=rec, vehicle=veh, frame=fr, x=x, y=y, speed=np.full(n, 8.0), accel=np.zeros(n),
                      lane=lane, length=np.full(n, 4.5), width=np.full(n, 1.8), vclass=np.full(n, 2),
                      recordings=infos).sort()


@pytest.mark.parametrize("chunk", [nbm.CHUNK_PAIRS, 50])
def test_matches_brute_force_on_a_random_dense_scene(monkeypatch, chunk):
    monkeypatch.setattr(nbm, "CHUNK_PAIRS", chunk)
    t = random_table(3)
    idx = track_index(t.recording, t.vehicle, t.frame)
    rows = np.arange(len(t))
    cand = rows - idx.row_start >= 30
    sample_rows = np.flatnonzero(cand)[::3]
    d_lat, d_lon = 5.49, 20.0
    got = nbm.find_neighbours(t.recording, t.frame, t.x, t.y, t.lane, cand, sample_rows, d_lat, d_lon)
    ref = brute_force(t, cand, sample_rows, d_lat, d_lon)
    off, ge, ds_ = got["offsets"], got["grid_end"], got["dist_start"]
    total_grid = 0
    for s, (grid, dist) in enumerate(ref):
        g = slice(off[s], ge[s])
        assert dict(zip(got["cell"][g].tolist(), got["row"][g].tolist())) == grid
        d = slice(ds_[s], off[s + 1])
        assert set(got["row"][d].tolist()) == dist
        assert np.all(got["dist"][d]) and not np.any(got["dist"][off[s]:ds_[s]])
        assert np.all(got["cell"][off[s]:ge[s]] >= 0) and np.all(got["cell"][ge[s]:off[s + 1]] == -1)
        total_grid += len(grid)
    assert total_grid > 3 * len(ref)  # the scene is dense enough to exercise the one-per-cell rule


def test_no_candidates_gives_empty_csr():
    got = nbm.find_neighbours(np.zeros(3, np.int32), np.arange(3), np.zeros(3), np.zeros(3), np.ones(3),
                              np.zeros(3, bool), np.array([0, 1]), 5.49, 27.432)
    assert got["offsets"].tolist() == [0, 0, 0] and len(got["row"]) == 0
