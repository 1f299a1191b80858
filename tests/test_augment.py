"""Training-batch augmentation (beyond the paper): left–right mirroring and position noise.

The mirror is checked against physics: the mirrored sample of a scene must be the sample of the
mirrored scene (x columns reflected about the road, lanes renumbered from the other side), for every
representation and both neighbourhoods, with left and right labels swapped; mirroring twice is the
identity. The noise: σ = 0 is the default bit for bit, the perturbation has std σ, is independent per
point, leaves the targets alone and reaches r and φ through the features; speed noise reaches the
speed at t, the moving frame and Vr, with one σ per sample.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import scenes
from trajpool.constants import FT
from trajpool.data.batch import (
    CLS_MIRROR,
    LAT_MIRROR,
    Augment,
    BatchAssembler,
    FeatureConfig,
    TrainingBatches,
    mirror_cell,
    mirror_heading,
)
from trajpool.data.store import Dataset
from trajpool.features import wrap_angle
from trajpool.train import distributed as D

LANES = 7  # lanes 2…5 (and 1…6) map to 7 − lane: the road reflected about the line between lanes 3 and 4

CONFIGS = [FeatureConfig(rep, nbh, angle_encoding=enc, vr=vr)
           for rep, enc, vr in (("cartesian", "raw", "paper"), ("polar", "raw", "paper"), ("polar", "sincos", "paper"),
                                ("polar_vr", "raw", "paper"), ("polar_vr", "raw", "range_rate"),
                                ("polar_vr", "sincos", "paper"))
           for nbh in ("grid", "distance")] + [FeatureConfig("polar_vr", "distance", d_lat=4.0)]  # + narrowed
FLOAT_FIELDS = ("hist", "fut", "hist_xy", "fut_xy", "ego_speed", "ego_heading")
EXACT_FIELDS = ("fut_mask", "lat", "lon", "cls", "index")


def mirrored_columns(cols: dict[str, np.ndarray], lanes: int = LANES) -> dict[str, np.ndarray]:
    """NGSIM columns (feet) of the scene seen from the other side: lane → ``lanes`` − lane and
    x → (lanes − 1)·12 ft − x, so a lane centre goes to the mirrored lane's centre."""
    return dict(cols, Local_X=(lanes - 1) * scenes.LANE_FT - cols["Local_X"], Lane_ID=lanes - cols["Lane_ID"])


def datasets(scene: str) -> tuple[Dataset, Dataset]:
    """The scene and its mirror, without lane roles (mirrored lanes would get the wrong ramps)."""
    cols = getattr(scenes, scene)().columns()
    lanes = int(cols["Lane_ID"].max() + cols["Lane_ID"].min())

    def make(c):
        return Dataset.from_tracks(scenes.to_table(c, location=None))

    return make(cols), make(mirrored_columns(cols, lanes))


@pytest.fixture(scope="module", params=["neighbour_scene", "causality_scene", "events_scene"])
def pair(request) -> tuple[Dataset, Dataset]:
    return datasets(request.param)


def everyone(n: int) -> Augment:
    return Augment(mirror=np.ones(n, dtype=bool))


def angle_channels(fc: FeatureConfig, name: str) -> list[int]:
    """The raw φ channel of a field, compared modulo 2π (a point straight beside the ego sits on the cut)."""
    if fc.representation == "cartesian" or name not in ("hist", "fut", "nbr_hist"):
        return []
    return [1] if name == "fut" or fc.angle_encoding == "raw" else []


def assert_close_field(a: torch.Tensor, b: torch.Tensor, angle: list[int], what: str, atol: float = 3e-4) -> None:
    a, b = a.double(), b.double()
    diff = (a - b).abs()
    for c in angle:
        diff[..., c] = wrap_angle(a[..., c] - b[..., c]).abs()
    assert diff.numel() == 0 or float(diff.max()) < atol, (what, float(diff.max()))


def match_neighbours(a, b) -> torch.Tensor:
    """(B, K) index into b's neighbour slots of each of a's neighbours (matched by their whole Cartesian
    history): within a sample the neighbours' order follows the grid columns, which the mirror swaps."""
    assert torch.equal(a.nbr_mask.sum(1), b.nbr_mask.sum(1))
    d = (a.nbr_xy[:, :, None] - b.nbr_xy[:, None]).abs().amax((-1, -2))  # (B, K, K)
    d = torch.where(a.nbr_mask[:, :, None] & b.nbr_mask[:, None], d, torch.full_like(d, math.inf))
    best = d.argmin(-1)
    got = d.gather(-1, best[..., None])[..., 0]
    assert torch.all(got[a.nbr_mask] < 3e-4), float(got[a.nbr_mask].max())
    for i in range(len(a)):  # one-to-one
        picked = best[i][a.nbr_mask[i]]
        assert len(torch.unique(picked)) == len(picked)
    return best


def assert_same_samples(a, b, fc: FeatureConfig) -> None:
    """Two batches of the same samples agree field by field (neighbours up to their order)."""
    assert a.representation == b.representation and a.hist.shape == b.hist.shape
    for name in FLOAT_FIELDS:
        angle = [0] if name == "ego_heading" else angle_channels(fc, name)
        x, y = getattr(a, name), getattr(b, name)
        if name == "ego_heading":
            x, y = x[:, None], y[:, None]
        assert_close_field(x, y, angle, name)
    for name in EXACT_FIELDS:
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    best = match_neighbours(a, b)
    m = a.nbr_mask
    for name in ("nbr_hist", "nbr_xy", "nbr_cell"):
        x = getattr(a, name)
        y = getattr(b, name).gather(1, best.view(*best.shape, *([1] * (x.dim() - 2))).expand_as(x))
        if name == "nbr_cell":
            assert torch.equal(x[m], y[m]), name
        else:
            assert_close_field(x[m], y[m], angle_channels(fc, name), name)


@pytest.mark.parametrize("fc", CONFIGS, ids=lambda fc: f"{fc.representation}-{fc.neighbourhood}-{fc.angle_encoding}-"
                                                       f"{fc.vr}-{fc.d_lat}")
def test_mirrored_sample_is_the_sample_of_the_mirrored_scene(pair, fc):
    ds, ds_m = pair
    idx = np.arange(ds.num_samples)
    assert ds_m.num_samples == len(idx)
    mirrored = BatchAssembler(ds, fc)(idx, everyone(len(idx)))
    of_mirror = BatchAssembler(ds_m, fc)(idx)
    assert_same_samples(mirrored, of_mirror, fc)
    # and back: mirroring the mirrored scene gives the original
    assert_same_samples(BatchAssembler(ds_m, fc)(idx, everyone(len(idx))), BatchAssembler(ds, fc)(idx), fc)


def test_mirror_swaps_the_lateral_labels_and_the_grid_columns():
    ds, _ = datasets("events_scene")
    asm = BatchAssembler(ds, FeatureConfig("cartesian", "grid"))
    idx = np.arange(ds.num_samples)
    plain, mirrored = asm(idx), asm(idx, everyone(len(idx)))
    lat = plain.lat.numpy()
    assert (lat == 1).any() and (lat == 2).any()  # the scene has left and right changes
    np.testing.assert_array_equal(mirrored.lat.numpy(), np.choose(lat, [0, 2, 1]))
    np.testing.assert_array_equal(mirrored.lon.numpy(), plain.lon.numpy())

    def col(b):
        return b.nbr_cell[b.nbr_mask] // 13

    assert sorted(col(mirrored).tolist()) == sorted((2 - col(plain)).tolist())


def test_mirror_maps_the_evaluation_classes_merge_and_left_to_right():
    ds = Dataset.from_tracks(scenes.to_table(scenes.events_scene().columns()))  # US-101 roles: merges
    asm = BatchAssembler(ds)
    idx = np.arange(ds.num_samples)
    cls = asm(idx).cls.numpy()
    assert {0, 1, 2, 3} <= set(cls.tolist())
    np.testing.assert_array_equal(asm(idx, everyone(len(idx))).cls.numpy(), np.choose(cls, [0, 3, 3, 2]))


def test_mirroring_twice_is_the_identity():
    rng = np.random.default_rng(0)
    h = rng.uniform(-np.pi, np.pi, 10_000).astype(np.float32)
    h[:4] = [np.pi, np.pi / 2, 0.0, -np.pi / 2]
    np.testing.assert_allclose(mirror_heading(mirror_heading(h)), h, atol=1e-6)
    once = mirror_heading(h)
    assert np.all(np.abs(once) <= np.float32(np.pi))  # stays within [−π, π]
    np.testing.assert_allclose(np.cos(once), -np.cos(h), atol=1e-6)  # the lateral direction flips
    np.testing.assert_allclose(np.sin(once), np.sin(h), atol=1e-6)  # the longitudinal one stays
    cells = np.arange(-1, 39)
    np.testing.assert_array_equal(mirror_cell(mirror_cell(cells)), cells)
    np.testing.assert_array_equal(mirror_cell(np.array([0, 12, 13, 19, 26, 38, -1])), [26, 38, 13, 19, 0, 12, -1])
    np.testing.assert_array_equal(LAT_MIRROR[LAT_MIRROR], [0, 1, 2])
    np.testing.assert_array_equal(CLS_MIRROR[CLS_MIRROR[[0, 2, 3]]], [0, 2, 3])  # keep, left, right
    assert CLS_MIRROR[CLS_MIRROR[1]] == 2  # a merge comes back as a plain left: the ramps are not mirrored


def test_a_mirror_mask_mirrors_exactly_the_masked_samples():
    ds, _ = datasets("causality_scene")
    asm = BatchAssembler(ds, FeatureConfig("polar_vr", "distance"))
    idx = np.arange(ds.num_samples)
    mask = np.random.default_rng(1).random(len(idx)) < 0.5
    mixed = asm(idx, Augment(mirror=mask))
    plain, mirrored = asm(idx), asm(idx, everyone(len(idx)))
    for name in ("hist", "fut", "hist_xy", "fut_xy", "nbr_hist", "nbr_xy", "nbr_cell", "ego_heading", "lat", "cls"):
        got = getattr(mixed, name)
        assert torch.equal(got[torch.from_numpy(mask)], getattr(mirrored, name)[torch.from_numpy(mask)]), name
        assert torch.equal(got[torch.from_numpy(~mask)], getattr(plain, name)[torch.from_numpy(~mask)]), name


# --- noise ---------------------------------------------------------------------------------------------

def _fields(batch) -> dict[str, torch.Tensor]:
    return {k: v for k, v in vars(batch).items() if isinstance(v, torch.Tensor)}


@pytest.mark.parametrize("fc", [FeatureConfig("cartesian", "grid"), FeatureConfig("polar_vr", "distance", d_lat=4.0)])
def test_no_augmentation_is_the_plain_batch_bit_for_bit(ds, fc):
    asm = BatchAssembler(ds, fc)
    idx = np.random.default_rng(0).permutation(ds.num_samples)[:256]
    plain = _fields(asm(idx))
    for off in (TrainingBatches(asm, seed=3), TrainingBatches(asm, mirror=0.0, noise=0.0, seed=3)):
        assert not off.augments
        got = _fields(off((2, 5, idx)))
        assert got.keys() == plain.keys()
        for k, v in plain.items():
            assert torch.equal(got[k], v) and got[k].dtype == v.dtype, k


def test_noise_has_std_sigma_per_point_and_leaves_the_targets_alone(ds):
    sigma = 0.3
    asm = BatchAssembler(ds, FeatureConfig("cartesian", "grid"))
    idx = np.arange(ds.num_samples)
    clean, noisy = asm(idx), TrainingBatches(asm, noise=sigma, seed=7)((1, 4, idx))
    for name in ("fut", "fut_xy", "fut_mask", "ego_speed", "ego_heading", "nbr_mask", "nbr_cell", "lat", "lon", "cls"):
        assert torch.equal(getattr(noisy, name), getattr(clean, name)), name
    d = (noisy.hist_xy - clean.hist_xy).double()  # (B, 16, 2)
    assert torch.all(d[:, 15] == 0)  # the ego at t is the origin O: exact
    ego = d[:, :15]
    assert float(ego.mean()) == pytest.approx(0.0, abs=0.01)
    assert float(ego.std()) == pytest.approx(sigma, rel=0.03)
    for axis in (0, 1):
        assert float(ego[..., axis].std()) == pytest.approx(sigma, rel=0.04)
    # per point, not a shift of the whole history: successive points are uncorrelated, the history mean
    # varies by σ/√15, not σ
    a, b = ego[:, :-1].reshape(-1), ego[:, 1:].reshape(-1)
    assert abs(float(torch.corrcoef(torch.stack((a, b)))[0, 1])) < 0.05
    assert float(ego.mean(1).std()) == pytest.approx(sigma / math.sqrt(15), rel=0.1)
    nb = (noisy.nbr_xy - clean.nbr_xy)[clean.nbr_mask].double()  # (N, 16, 2), every point of a neighbour
    assert nb.shape[0] > 1000 and float(nb.std()) == pytest.approx(sigma, rel=0.03)
    assert torch.all((noisy.nbr_xy - clean.nbr_xy)[~clean.nbr_mask] == 0)
    assert torch.equal(noisy.hist, noisy.hist_xy)  # Cartesian inputs are the noisy positions


def test_noise_reaches_polar_features_consistently(ds):
    sigma = 0.5
    idx = np.arange(ds.num_samples)
    cart = TrainingBatches(BatchAssembler(ds, FeatureConfig("cartesian", "grid")), noise=sigma, seed=2)((0, 9, idx))
    polar = TrainingBatches(BatchAssembler(ds, FeatureConfig("polar_vr", "grid")), noise=sigma, seed=2)((0, 9, idx))
    assert torch.equal(polar.hist_xy, cart.hist_xy) and torch.equal(polar.nbr_xy, cart.nbr_xy)  # same draws
    xy = torch.cat((polar.hist_xy[:, :15].reshape(-1, 2), polar.nbr_xy[polar.nbr_mask].reshape(-1, 2))).double()
    rphi = torch.cat((polar.hist[:, :15, :2].reshape(-1, 2), polar.nbr_hist[polar.nbr_mask][..., :2].reshape(-1, 2)))
    rphi = rphi.double()
    np.testing.assert_allclose(rphi[..., 0].numpy(), xy.norm(dim=-1).numpy(), atol=1e-5)
    np.testing.assert_allclose(wrap_angle(rphi[..., 1] - torch.atan2(xy[..., 1], xy[..., 0])).numpy(), 0, atol=1e-5)
    np.testing.assert_allclose(polar.hist[:, 15, :2].numpy(), np.stack((0 * polar.ego_heading, polar.ego_heading), 1),
                               atol=1e-6)  # the ego at t: r = 0, φ = its heading
    clean = BatchAssembler(ds, FeatureConfig("polar_vr", "grid"))(idx)
    assert torch.equal(polar.fut, clean.fut)
    assert not torch.allclose(polar.nbr_hist[..., 2], clean.nbr_hist[..., 2])  # Vr sees the noisy φ


def test_speed_noise_reaches_every_speed_reader_and_nothing_else(ds):
    """The recorded speeds of the histories get σ ~ U(0, σ_max) per sample; positions, headings, labels
    and targets stay; the moving frame and Vr are computed from the noisy speeds."""
    sigma_max = 0.6
    idx = np.arange(ds.num_samples)
    fc = FeatureConfig("cartesian", "grid", frame="moving")
    clean = BatchAssembler(ds, fc)(idx)
    noisy = TrainingBatches(BatchAssembler(ds, fc), speed_noise=sigma_max, seed=3)((0, 2, idx))
    for name in ("hist_xy", "fut", "fut_xy", "fut_mask", "nbr_xy", "nbr_mask", "ego_heading", "lat", "lon", "cls"):
        assert torch.equal(getattr(noisy, name), getattr(clean, name)), name
    fast = clean.ego_speed > 4 * sigma_max  # no clipping at 0 in these
    dv = (noisy.ego_speed - clean.ego_speed)[fast].double()
    assert fast.sum() > 500 and float(dv.mean()) == pytest.approx(0.0, abs=0.03)
    assert float(dv.std()) == pytest.approx(sigma_max / math.sqrt(3), rel=0.1)  # E σ² = σ_max² / 3
    assert torch.all(noisy.ego_speed >= 0)
    # the moving frame subtracts the noisy speed at t: y_j − v(t)·sin h(t)·(t_j − t)
    from trajpool.data.batch import HIST_TIMES

    vy = (noisy.ego_speed * torch.sin(noisy.ego_heading)).unsqueeze(1) * torch.from_numpy(HIST_TIMES)
    np.testing.assert_allclose(noisy.hist[..., 1].numpy(), (noisy.hist_xy[..., 1] - vy).numpy(), atol=1e-4)
    # one σ per sample: some samples nearly clean, some near σ_max, and Vr of the sample's neighbours shares it
    vr = FeatureConfig("polar_vr", "grid")
    c2 = BatchAssembler(ds, vr)(idx)
    n2 = TrainingBatches(BatchAssembler(ds, vr), speed_noise=sigma_max, seed=3)((0, 2, idx))
    assert torch.equal(n2.ego_speed, noisy.ego_speed) and torch.equal(n2.fut, c2.fut)  # same draws; targets kept
    assert torch.equal(n2.hist[..., :2], c2.hist[..., :2])  # r, φ from positions: untouched
    ego_sd = (n2.hist[..., 2] - c2.hist[..., 2]).std(1)  # (B,) Vr noise per sample
    assert float(ego_sd.min()) < 0.1 * sigma_max and float(ego_sd.max()) > 0.8 * sigma_max
    nbr_d = (n2.nbr_hist[..., 2] - c2.nbr_hist[..., 2]).abs()  # (B, K, 16)
    has = c2.nbr_mask.any(1)
    nbr_sd = (nbr_d.sum((1, 2)) / (16 * c2.nbr_mask.sum(1)).clamp(min=1))[has]
    assert float(torch.corrcoef(torch.stack((ego_sd[has], nbr_sd)).double())[0, 1]) > 0.5


def test_draws_are_a_pure_function_of_seed_epoch_and_step(ds):
    asm = BatchAssembler(ds, FeatureConfig("polar", "distance"))
    idx = np.arange(0, ds.num_samples, 3)

    def make(seed):
        return TrainingBatches(asm, mirror=0.5, noise=0.2, seed=seed)

    a, b = make(0)((3, 7, idx)), make(0)((3, 7, idx))
    assert torch.equal(a.hist, b.hist) and torch.equal(a.nbr_hist, b.nbr_hist) and torch.equal(a.lat, b.lat)
    for other in (make(1)((3, 7, idx)), make(0)((4, 7, idx)), make(0)((3, 8, idx))):
        assert not torch.equal(a.hist, other.hist)
    flips = TrainingBatches(asm, mirror=0.3, seed=0).draw(np.arange(20_000), 0, 0).mirror
    assert flips.mean() == pytest.approx(0.3, abs=0.015)


def test_rank_shares_are_slices_of_the_one_process_batch(ds):
    """DDP: each rank's share of the global batch is augmented as the one-process batch's samples."""
    asm = BatchAssembler(ds, FeatureConfig("polar_vr", "distance"))
    idx = np.random.default_rng(5).permutation(ds.num_samples)[:300]
    whole = TrainingBatches(asm, mirror=0.5, noise=0.2, speed_noise=1.0, seed=4)((2, 3, idx))
    world = 3
    for rank in range(world):
        share = TrainingBatches(asm, mirror=0.5, noise=0.2, speed_noise=1.0, seed=4, rank=rank,
                                world=world)((2, 3, idx))
        sl = slice(rank * 100, (rank + 1) * 100)
        np.testing.assert_array_equal(share.index.numpy(), D.rank_slice(idx, D.DistInfo(rank, world)))
        for name in ("hist", "fut", "hist_xy", "ego_speed", "ego_heading", "lat", "cls"):
            assert torch.equal(getattr(share, name), getattr(whole, name)[sl]), (rank, name)
        k = share.nbr_mask.shape[1]
        for name in ("nbr_hist", "nbr_xy", "nbr_mask", "nbr_cell"):
            assert torch.equal(getattr(share, name), getattr(whole, name)[sl, :k]), (rank, name)


def test_augmented_assembly_keeps_shapes_dtypes_and_finite_values(ds):
    for fc in CONFIGS:
        asm = BatchAssembler(ds, fc)
        idx = np.arange(0, ds.num_samples, 5)
        plain, aug = asm(idx), TrainingBatches(asm, mirror=0.5, noise=0.1, speed_noise=1.0, seed=0)((0, 0, idx))
        for k, v in _fields(plain).items():
            got = getattr(aug, k)
            assert got.shape == v.shape and got.dtype == v.dtype, k
            if got.is_floating_point():
                assert torch.isfinite(got).all(), k
        assert torch.all(aug.nbr_hist[~aug.nbr_mask] == 0) and torch.all(aug.nbr_cell[~aug.nbr_mask] == -1)
        assert torch.all(aug.fut[~aug.fut_mask] == 0)


def test_mirror_reflects_a_known_neighbour(ds):
    """By hand: vehicle 16, 12 ft to the left and 30 ft ahead in cell (left, row 8), is mirrored to 12 ft to
    the right, cell (right, row 8), φ = π − atan2(30, −12) ft."""
    k = ds.sample_keys()
    s = int(np.flatnonzero((k["vehicle"] == 10) & (k["frame"] == scenes.T_EGO))[0])
    b = BatchAssembler(ds, FeatureConfig("polar", "grid"))([s], everyone(1))
    at_t = b.nbr_xy[0, :, -1]
    want = torch.tensor([12 * FT, 30 * FT])
    j = int(((at_t - want).abs().amax(-1) + 1e3 * ~b.nbr_mask[0]).argmin())
    np.testing.assert_allclose(at_t[j].numpy(), want.numpy(), atol=1e-4)
    assert int(b.nbr_cell[0, j]) == 2 * 13 + 8
    np.testing.assert_allclose(float(b.nbr_hist[0, j, -1, 1]), math.atan2(30, 12), atol=1e-5)
    np.testing.assert_allclose(float(b.ego_heading[0]), math.pi / 2, atol=1e-6)
