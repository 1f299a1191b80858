"""Batch assembly: shapes, masks and features against hand-computed numbers (docs/reference.md §4)."""

import math

import numpy as np
import pytest
import torch

import scenes
from trajpool.constants import FT
from trajpool.data.batch import BatchAssembler, FeatureConfig
from trajpool.data.build import PrepareConfig
from trajpool.data.dataset import Dataset
from trajpool.errors import TrajpoolError

DX16, DY16 = -12 * FT, 30 * FT  # vehicle 16 at T_EGO relative to the ego (left lane, 30 ft ahead)


def sample_of(ds, vid, frame):
    k = ds.sample_keys()
    return int(np.flatnonzero((k["vehicle"] == vid) & (k["frame"] == frame))[0])


def slot(batch, vid):
    """Index along K of vehicle ``vid`` in a one-sample batch of the ego at T_EGO (found by position at t)."""
    want = np.array([_dx(vid), scenes.NEIGHBOURS[vid][1] * FT])
    for k in range(batch.nbr_xy.shape[1]):
        if batch.nbr_mask[0, k] and np.allclose(batch.nbr_xy[0, k, -1].numpy(), want, atol=1e-4):
            return k
    raise AssertionError(f"vehicle {vid} is not in the batch")


def _dx(vid):
    lane = scenes.NEIGHBOURS[vid][0]
    if vid == 21:
        return 5.5
    return (lane - 3) * 12 * FT


@pytest.mark.parametrize("rep, nbh, f_in, f_out", [
    ("cartesian", "grid", 2, 2), ("polar", "distance", 2, 2), ("polar_vr", "distance", 3, 3),
    ("polar_vr", "grid", 3, 3)])
def test_shapes_dtypes_and_masks(ds, rep, nbh, f_in, f_out):
    fc = FeatureConfig(representation=rep, neighbourhood=nbh)
    assert fc.input_dim == f_in
    idx = np.arange(0, ds.num_samples, 7)
    b = BatchAssembler(ds, fc)(idx)
    B = len(idx)
    k = b.nbr_mask.shape[1]
    lo, hi = ds.neighbour_range(nbh)
    assert k == max(int((hi[idx] - lo[idx]).max()), 1)
    assert b.hist.shape == (B, 16, f_in) and b.nbr_hist.shape == (B, k, 16, f_in)
    assert b.fut.shape == (B, 25, f_out) and b.fut_mask.shape == (B, 25)
    assert b.hist_xy.shape == (B, 16, 2) and b.fut_xy.shape == (B, 25, 2) and b.nbr_xy.shape == (B, k, 16, 2)
    for t in (b.hist, b.nbr_hist, b.fut, b.hist_xy, b.fut_xy, b.nbr_xy, b.ego_speed, b.ego_heading):
        assert t.dtype == torch.float32 and torch.isfinite(t).all()
    for t in (b.nbr_cell, b.lat, b.lon, b.cls, b.index):
        assert t.dtype == torch.int64
    assert b.nbr_mask.dtype == torch.bool and b.fut_mask.dtype == torch.bool
    np.testing.assert_array_equal(b.nbr_mask.sum(1).numpy(), hi[idx] - lo[idx])
    assert torch.all(b.nbr_hist[~b.nbr_mask] == 0) and torch.all(b.nbr_cell[~b.nbr_mask] == -1)
    assert torch.all(b.fut[~b.fut_mask] == 0)
    if nbh == "grid":
        assert torch.all(b.nbr_cell[b.nbr_mask] >= 0)
    np.testing.assert_array_equal(b.index.numpy(), idx)
    np.testing.assert_array_equal(b.lat.numpy(), ds.labels["lat"][idx])


def test_cartesian_values_and_future_mask(ds):
    s = sample_of(ds, 10, scenes.T_EGO)
    b = BatchAssembler(ds, FeatureConfig("cartesian", "grid"))([s])
    # the ego drives straight at 30 ft/s: history points 3.0, 2.8 … 0 s before t, future 0.2 … 5 s after
    tau = np.arange(-15, 1) * 0.2
    np.testing.assert_allclose(b.hist_xy[0].numpy(), np.stack([0 * tau, 30 * FT * tau], 1), atol=1e-4)
    assert torch.equal(b.hist, b.hist_xy)
    assert b.fut_mask[0].all()
    np.testing.assert_allclose(b.fut_xy[0, :, 1].numpy(), 30 * FT * np.arange(1, 26) * 0.2, atol=1e-4)
    k = slot(b, 16)  # 35 ft/s, relative to the fixed origin O (the ego at t): Δy(τ) = 30 + 35·τ ft
    np.testing.assert_allclose(b.nbr_xy[0, k, :, 1].numpy(), (30 + 35 * tau) * FT, atol=1e-4)
    np.testing.assert_allclose(b.nbr_xy[0, k, :, 0].numpy(), DX16, atol=1e-4)
    assert b.nbr_cell[0, k] == 8
    np.testing.assert_allclose(b.ego_speed.numpy(), 30 * FT, atol=1e-5)
    np.testing.assert_allclose(b.ego_heading.numpy(), math.pi / 2, atol=1e-6)
    # a track's last sample: frames t+2 … end exist, the rest is masked
    last = sample_of(ds, 10, 146)
    b2 = BatchAssembler(ds)([last])
    assert b2.fut_mask[0].tolist() == [True, True] + [False] * 23
    assert torch.all(b2.fut_xy[0, 2:] == 0)


def test_polar_values(ds):
    s = sample_of(ds, 10, scenes.T_EGO)
    b = BatchAssembler(ds, FeatureConfig("polar", "grid"))([s])
    # ego at t: r = 0, φ = its heading (π/2); earlier points straight behind: φ = −π/2
    np.testing.assert_allclose(b.hist[0, -1].numpy(), [0.0, math.pi / 2], atol=1e-6)
    np.testing.assert_allclose(b.hist[0, 0].numpy(), [90 * FT, -math.pi / 2], atol=1e-4)
    k = slot(b, 16)
    np.testing.assert_allclose(b.nbr_hist[0, k, -1].numpy(), [math.hypot(DX16, DY16), math.atan2(DY16, DX16)],
                               atol=1e-5)
    np.testing.assert_allclose(b.fut[0, :, 0].numpy(), 30 * FT * np.arange(1, 26) * 0.2, atol=1e-4)
    np.testing.assert_allclose(b.fut[0, :, 1].numpy(), math.pi / 2, atol=1e-6)


def test_radial_velocity_by_hand(ds):
    s = sample_of(ds, 10, scenes.T_EGO)
    paper = BatchAssembler(ds, FeatureConfig("polar_vr", "grid"))([s])
    tau = np.arange(-15, 1) * 0.2
    k = slot(paper, 16)  # straight at 35 ft/s: Vr = 5 ft/s · cos(π/2 − φ) = 5 ft/s · sin φ
    phi = np.arctan2((30 + 35 * tau) * FT, DX16)
    np.testing.assert_allclose(paper.nbr_hist[0, k, :, 2].numpy(), 5 * FT * np.sin(phi), atol=1e-5)
    np.testing.assert_allclose(paper.hist[0, :, 2].numpy(), 0.0, atol=1e-5)  # ego at constant speed
    # vehicle 21 drifts right at 1 ft/s: heading θ = atan2(30, 1), speed √901 ft/s
    k = slot(paper, 21)
    x21 = 5.5 + 1 * FT * tau
    y21 = (60 + 30 * tau) * FT
    phi = np.arctan2(y21, x21)
    theta = math.atan2(30, 1)
    np.testing.assert_allclose(paper.nbr_hist[0, k, :, 2].numpy(),
                               (math.sqrt(901) - 30) * FT * np.cos(theta - phi), atol=1e-4)
    # the future in model space is (r, φ, Vr) of the ego itself: Vr = 0 at constant speed
    np.testing.assert_allclose(paper.fut[0, :, 2].numpy(), 0.0, atol=1e-5)


def test_translation_invariance():
    cols = scenes.neighbour_scene().columns()
    a = Dataset.from_tracks(scenes.to_table(cols))
    shifted = dict(cols, Local_X=cols["Local_X"] + 300.0, Local_Y=cols["Local_Y"] + 1500.0)
    b = Dataset.from_tracks(scenes.to_table(shifted))
    idx = np.arange(a.num_samples)
    for fc in (FeatureConfig("cartesian", "grid"), FeatureConfig("polar_vr", "distance")):
        ba, bb = BatchAssembler(a, fc)(idx), BatchAssembler(b, fc)(idx)
        for name in ("hist", "nbr_hist", "fut", "nbr_mask", "nbr_cell", "fut_mask", "ego_heading"):
            x, y = getattr(ba, name), getattr(bb, name)
            assert x.shape == y.shape
            if x.dtype == torch.float32:
                np.testing.assert_allclose(x.numpy(), y.numpy(), atol=2e-4)
            else:
                assert torch.equal(x, y)


def test_no_neighbours_still_gives_k_of_one():
    ds = Dataset.from_tracks(scenes.to_table(scenes.maneuver_scene().columns()))
    b = BatchAssembler(ds, FeatureConfig("polar", "distance"))(np.arange(5))
    assert b.nbr_mask.shape == (5, 1) and not b.nbr_mask.any()
    assert torch.all(b.nbr_hist == 0) and torch.all(b.nbr_cell == -1)


def test_narrower_distance_neighbourhood_masks_and_wider_is_refused(ds):
    s = sample_of(ds, 10, scenes.T_EGO)
    wide = BatchAssembler(ds, FeatureConfig("cartesian", "distance"))([s])
    narrow = BatchAssembler(ds, FeatureConfig("cartesian", "distance", d_lon=10 * FT))([s])
    assert wide.nbr_mask.sum() == 7
    at_t = narrow.nbr_xy[0, :, -1][narrow.nbr_mask[0]]
    assert len(at_t) == 2 and torch.all(at_t[:, 1].abs() <= 10 * FT + 1e-5)  # vehicles 11 and 12 (±7.5 ft)
    with pytest.raises(TrajpoolError, match="wider"):
        BatchAssembler(ds, FeatureConfig("cartesian", "distance", d_lat=8.0))


def test_bad_feature_config_raises():
    with pytest.raises(ValueError, match="representation"):
        FeatureConfig(representation="spherical")


def test_accepts_tensor_and_list_indices(ds):
    asm = BatchAssembler(ds)
    a = asm(torch.tensor([3, 1, 4]))
    b = asm([3, 1, 4])
    assert torch.equal(a.hist, b.hist) and a.index.tolist() == [3, 1, 4]


def test_prepare_config_d_lat_changes_distance_set():
    ds = Dataset.from_tracks(scenes.to_table(scenes.neighbour_scene().columns()), PrepareConfig(d_lat=6.0))
    b = BatchAssembler(ds, FeatureConfig("cartesian", "distance", d_lat=6.0))([sample_of(ds, 10, scenes.T_EGO)])
    assert b.nbr_mask.sum() == 8  # vehicle 21 (Δx = 5.5 m) joins


def test_numpy_polar_matches_features_cart_to_polar():
    from trajpool.features.representations import cart_to_polar, polar_np

    rng = np.random.default_rng(0)
    xy = rng.normal(0, 10, (200, 2)).astype(np.float32)
    xy[:5] = 0.0  # r = 0: φ falls back to the heading
    xy[5] = [-3.0, 0.0]  # straight left: φ = π on both sides of the cut
    heading = rng.uniform(-np.pi, np.pi, 200).astype(np.float32)
    ref = cart_to_polar(torch.from_numpy(xy), heading=torch.from_numpy(heading)).numpy()
    np.testing.assert_allclose(polar_np(xy, heading), ref, atol=1e-6)


def test_moving_frame_removes_the_ego_speed_from_the_inputs_only(ds):
    """frame="moving": the ego at constant 30 ft/s has an all-zero history; neighbour 16 (35 ft/s)
    shows its 5 ft/s relative to the ego: Δy(τ) = 30 + 5·τ ft; lateral positions, hist_xy, the targets
    and the neighbour positions at t (the pooling's input) are those of the fixed frame."""
    s = sample_of(ds, 10, scenes.T_EGO)
    fixed = BatchAssembler(ds, FeatureConfig("cartesian", "grid"))([s])
    moving = BatchAssembler(ds, FeatureConfig("cartesian", "grid", frame="moving"))([s])
    tau = np.arange(-15, 1) * 0.2
    np.testing.assert_allclose(moving.hist[0].numpy(), 0.0, atol=1e-4)
    k = slot(moving, 16)
    np.testing.assert_allclose(moving.nbr_hist[0, k, :, 1].numpy(), (30 + 5 * tau) * FT, atol=1e-4)
    np.testing.assert_allclose(moving.nbr_hist[0, k, :, 0].numpy(), fixed.nbr_hist[0, k, :, 0].numpy())
    torch.testing.assert_close(moving.nbr_hist[:, :, -1], fixed.nbr_hist[:, :, -1])
    for name in ("hist_xy", "fut", "fut_xy", "nbr_xy", "nbr_mask", "nbr_cell", "ego_speed", "lat", "lon"):
        assert torch.equal(getattr(moving, name), getattr(fixed, name)), name
    assert not torch.equal(moving.hist, fixed.hist)
    with pytest.raises(ValueError, match="frame='moving' is for Cartesian"):
        FeatureConfig("polar_vr", frame="moving")
    with pytest.raises(ValueError, match="frame"):
        FeatureConfig(frame="rotating")


# ---- memory: assembling batches does not load the memory-mapped dataset ---------------------------------

MEMORY_CHILD = '''
import json, sys
import numpy as np
import torch
from trajpool.data.batch import BatchAssembler, FeatureConfig
from trajpool.data.dataset import open_dataset

def kib(key):  # a line of /proc/self/status, in KiB
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith(key + ":"))

torch.set_num_threads(1)
before = kib("RssAnon")
ds = open_dataset(sys.argv[1])
asm = BatchAssembler(ds, FeatureConfig(representation="polar_vr", neighbourhood="distance"))
rng = np.random.default_rng(0)
peak = kib("RssAnon")
for _ in range(30):  # batches from all over the dataset
    b = asm(np.sort(rng.choice(ds.num_samples, 256, replace=False)))
    peak = max(peak, kib("RssAnon"))
print(json.dumps({"anon_growth_kib": peak - before, "rss_file_kib": kib("RssFile"),
                  "rows": int(len(ds.tracks["x"])), "samples": ds.num_samples}))
'''


def test_training_batches_do_not_load_the_dataset(tmp_path):
    """In a fresh process, opening a ~0.6 M-row dataset, building the assembler and assembling batches
    from all over it grows the private (anonymous) memory by a small fraction of the dataset's size on
    disk: the assembler's one packed copy (16 bytes per row: x, y, speed, heading as float32) and the
    batches; the rest stays file-backed pages the kernel can drop. The full-size figures (6 M rows,
    prepare and one epoch) are in ``benchmarks/bench_memory.py``."""
    import json
    import subprocess
    import sys

    from trajpool.data.prepare import write_dataset
    from trajpool.data.synthetic import synthetic_table

    out = write_dataset(synthetic_table(600_000, seed=1, n_frames=3600), tmp_path / "big")
    size_kib = sum(f.stat().st_size for f in out.rglob("*") if f.is_file()) / 1024
    proc = subprocess.run([sys.executable, "-c", MEMORY_CHILD, str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    packed = r["rows"] * 16 / 1024  # the assembler's float32 (x, y, speed, heading) per row
    print(f"\n[memory] dataset {size_kib / 1024:.0f} MiB on disk, {r['rows']:,} rows: private memory "
          f"+{r['anon_growth_kib'] / 1024:.0f} MiB (packed copy {packed / 1024:.0f} MiB), "
          f"file-backed {r['rss_file_kib'] / 1024:.0f} MiB")
    assert r["anon_growth_kib"] < 0.35 * size_kib, r
    assert r["anon_growth_kib"] < packed + 40 * 1024, r  # the packed copy + batches, nothing per sample × K


def test_gather_then_encode_is_the_batch_and_an_augmentation_acts_before_the_features(ds):
    """Batch assembly is gather → augmentations → encode. A test augmentation that mirrors the scene
    left–right (x → 2·x_O − x about the ego at t, heading θ → π − θ) must reach every feature: φ → π − φ,
    Vr unchanged, the targets mirrored too."""
    from trajpool.data.batch import Gathered

    class Mirror:
        def __call__(self, g: Gathered, rng: np.random.Generator) -> Gathered:
            x0 = g.ego[:, 15, 0].copy()
            g.ego[..., 0] = 2 * x0[:, None] - g.ego[..., 0]
            g.nbr[..., 0] = 2 * x0[g.owner][:, None] - g.nbr[..., 0]
            for a in (g.ego, g.nbr):
                a[..., 3] = np.float32(np.pi) - a[..., 3]
            return g

    idx = np.arange(0, ds.num_samples, 5)
    fc = FeatureConfig("polar_vr", "distance")
    plain = BatchAssembler(ds, fc)
    direct = plain(idx)
    again = plain.encode(plain.gather(idx))
    for name in ("hist", "nbr_hist", "fut", "nbr_mask", "fut_xy", "ego_heading"):
        assert torch.equal(getattr(direct, name), getattr(again, name)), name
    mirrored = BatchAssembler(ds, fc, augmentations=[Mirror()])(idx, np.random.default_rng(0))
    valid = direct.nbr_mask
    np.testing.assert_allclose(mirrored.fut_xy[..., 0].numpy(), -direct.fut_xy[..., 0].numpy(), atol=1e-4)
    np.testing.assert_allclose(mirrored.hist[..., 2].numpy(), direct.hist[..., 2].numpy(), atol=1e-4)  # Vr
    np.testing.assert_allclose(mirrored.nbr_hist[..., 2][valid].numpy(), direct.nbr_hist[..., 2][valid].numpy(),
                               atol=1e-4)
    phi, phi_m = direct.nbr_hist[..., 1][valid], mirrored.nbr_hist[..., 1][valid]
    np.testing.assert_allclose(np.cos(phi_m.numpy()), -np.cos(phi.numpy()), atol=1e-4)  # φ → π − φ
    np.testing.assert_allclose(np.sin(phi_m.numpy()), np.sin(phi.numpy()), atol=1e-4)
    with pytest.raises(ValueError, match="needs the batch's rng"):
        BatchAssembler(ds, fc, augmentations=[Mirror()])(idx)
