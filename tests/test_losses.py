"""Losses: hand-computed values, masks, the polar → Cartesian density (Jacobian) and the CV baseline;
finite losses and gradients of every model on degenerate scenes."""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch.distributions import MultivariateNormal

from trajpool.data.batch import BatchAssembler
from trajpool.data.dataset import Dataset
from trajpool.data.synthetic import random_batch
from trajpool.data.tracks import US101_LANE_ROLES, RecordingInfo, TrackTable
from trajpool.evaluate.evaluate import feature_config_for
from trajpool.features.representations import cart_to_polar, polar_to_cart
from trajpool.models import MODELS, create_model
from trajpool.models.losses import maneuver_loss, mse_loss, nll_loss, nll_xy
from trajpool.models.normalization import feature_stats
from trajpool.models.prediction import Prediction

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py: one intra-op thread for tiny tensors


def _pred(rep, mean, tril, log_w=None, lat=None, lon=None):
    b, m = mean.shape[:2]
    return Prediction(rep, mean, tril, torch.zeros(b, m) if log_w is None else log_w, lat, lon)


def _polar_batch_at(points_xy: torch.Tensor) -> "object":
    """A polar batch whose every future step is the given Cartesian point (N, 2) (only the future
    fields have N rows: the losses read nothing else)."""
    n = points_xy.shape[0]
    base = random_batch(1, "polar", seed=0)
    fut_xy = points_xy.unsqueeze(1).expand(n, 25, 2).contiguous()
    return replace(base, fut_xy=fut_xy, fut=cart_to_polar(fut_xy), fut_mask=torch.ones(n, 25, dtype=torch.bool))


def test_polar_cartesian_round_trip_and_origin_heading():
    xy = torch.randn(1000, 2, dtype=torch.float64) * 20
    assert torch.allclose(polar_to_cart(cart_to_polar(xy)), xy, atol=1e-9)
    rphi = cart_to_polar(torch.zeros(3, 2), heading=torch.tensor([0.1, 1.5, -2.0]))
    assert torch.allclose(rphi[:, 1], torch.tensor([0.1, 1.5, -2.0])) and (rphi[:, 0] == 0).all()


def test_nll_xy_of_polar_gaussian_is_change_of_variables_on_a_point():
    mean = torch.tensor([20.0, math.pi / 2]).view(1, 1, 1, 2).expand(1, 1, 25, 2)
    tril = torch.tensor([[1.0, 0.0], [0.01, 0.05]]).expand(1, 1, 25, 2, 2)
    point = torch.tensor([[1.5, 19.0]])
    got = nll_xy(_pred("polar", mean, tril), _polar_batch_at(point))[0, 0]
    r, phi = float(point.norm()), math.atan2(19.0, 1.5)
    ref = MultivariateNormal(mean[0, 0, 0].double(), scale_tril=tril[0, 0, 0].double())
    expected = -(ref.log_prob(torch.tensor([r, phi], dtype=torch.float64)) - math.log(r))
    assert got.item() == pytest.approx(expected.item(), rel=1e-5)


def test_polar_density_in_xy_integrates_to_one():
    """p_xy = p_rφ / r must integrate to 1 over the plane (without the 1/r it would be ~r̄ = 20)."""
    step = 0.08
    xs = torch.arange(-8.0, 8.0, step) + step / 2
    ys = torch.arange(12.0, 28.0, step) + step / 2
    gx, gy = torch.meshgrid(xs, ys, indexing="ij")
    pts = torch.stack((gx.reshape(-1), gy.reshape(-1)), -1)
    mean = torch.tensor([20.0, math.pi / 2]).view(1, 1, 1, 2).expand(pts.shape[0], 1, 25, 2)
    tril = torch.tensor([[1.0, 0.0], [0.02, 0.08]]).expand(pts.shape[0], 1, 25, 2, 2)
    nll = nll_xy(_pred("polar", mean, tril), _polar_batch_at(pts))[:, 0]
    integral = torch.exp(-nll.double()).sum().item() * step * step
    assert integral == pytest.approx(1.0, abs=0.01)


def test_nll_xy_of_polar_vr_marginalises_vr_and_masks_steps():
    b = random_batch(6, "polar_vr", seed=2)
    mask = b.fut_mask.clone()
    mask[0, 20:] = False
    b = replace(b, fut_mask=mask)
    g = torch.Generator().manual_seed(0)
    mean = b.fut.unsqueeze(1) + 0.3 * torch.randn(6, 1, 25, 3, generator=g)
    tril = torch.tril(torch.randn(6, 1, 25, 3, 3, generator=g) * 0.2) + torch.eye(3)
    nll = nll_xy(_pred("polar_vr", mean, tril), b)
    cov2 = (tril @ tril.transpose(-1, -2))[..., :2, :2]
    ref = -MultivariateNormal(mean[..., :2], covariance_matrix=cov2).log_prob(b.fut[:, None, :, :2])[:, 0]
    ref = ref + torch.log(b.fut[..., 0])
    assert torch.isnan(nll[~b.fut_mask]).all()
    assert torch.allclose(nll[b.fut_mask], ref[b.fut_mask], rtol=1e-4, atol=1e-4)


def test_mse_loss_hand_value_and_mask():
    b = random_batch(2, "cartesian", seed=0)
    mask = torch.zeros(2, 25, dtype=torch.bool)
    mask[0, :10] = True
    fut = torch.zeros(2, 25, 2)
    fut[0, :, 0] = 2.0  # error 2 in x, 0 in y on valid steps → mean over channels = 2
    fut[1] = 1000.0  # masked: must not count
    b = replace(b, fut=fut, fut_xy=fut, fut_mask=mask)
    pred = _pred("cartesian", torch.zeros(2, 1, 25, 2), torch.eye(2).expand(2, 1, 25, 2, 2))
    assert mse_loss(pred, b).item() == pytest.approx(2.0)


def test_nll_loss_is_the_mixture_over_modes_and_ignores_masked_steps():
    b = random_batch(4, "cartesian", seed=1)
    g = torch.Generator().manual_seed(1)
    mean = b.fut.unsqueeze(1) + torch.randn(4, 9, 25, 2, generator=g)
    tril = torch.diag_embed(torch.rand(4, 9, 25, 2, generator=g) + 0.5)
    log_w = torch.log_softmax(torch.randn(4, 9, generator=g), 1)
    pred = _pred("cartesian", mean, tril, log_w)
    comp = MultivariateNormal(mean.double(), scale_tril=tril.double()).log_prob(b.fut.unsqueeze(1).double())
    per_step = -torch.log((torch.exp(comp) * torch.exp(log_w.double()).unsqueeze(-1)).sum(1))
    expected = per_step[b.fut_mask].mean()
    assert nll_loss(pred, b).item() == pytest.approx(expected.item(), rel=1e-5)
    # nll_xy is the same per step (Cartesian: no Jacobian)
    assert torch.allclose(nll_xy(pred, b)[b.fut_mask].double(), per_step[b.fut_mask], rtol=1e-5)
    noisy = replace(b, fut=torch.where(b.fut_mask.unsqueeze(-1), b.fut, torch.full_like(b.fut, 1e9)))
    assert nll_loss(pred, noisy).item() == pytest.approx(nll_loss(pred, b).item())


def test_mse_loss_of_a_polar_prediction_is_in_model_space_by_hand():
    # the truth 60 m ahead on the lane centre; the prediction at the same range, 0.05 rad to the side:
    # 60 sin(0.05) ≈ 3.0 m off across the lanes, but in model space (the paper's) 0.05² / 2 (φ in radians)
    truth = torch.tensor([[0.0, 60.0]])
    b = _polar_batch_at(truth)
    phi = math.pi / 2 + 0.05
    mean = torch.tensor([60.0, phi]).expand(1, 1, 25, 2).clone()
    pred = _pred("polar", mean, torch.eye(2).expand(1, 1, 25, 2, 2) * 0.1)
    assert mse_loss(pred, b).item() == pytest.approx(0.05 ** 2 / 2, rel=1e-4)


def test_angle_differences_are_wrapped():
    b = random_batch(1, "polar", seed=0)
    fut = b.fut.clone()
    fut[..., 1] = math.pi - 0.01
    b = replace(b, fut=fut)
    mean = fut.unsqueeze(1).clone()
    mean[..., 1] = -math.pi + 0.01  # 0.02 rad away across the ±π cut, not 2π - 0.02
    pred = _pred("polar", mean, torch.eye(2).expand(1, 1, 25, 2, 2) * 0.1)
    assert mse_loss(pred, b).item() == pytest.approx(0.02 ** 2 / 2, rel=1e-3)


def test_maneuver_loss_is_sum_of_both_cross_entropies_and_zero_without_heads():
    b = random_batch(8, "cartesian", seed=3)
    lat, lon = torch.randn(8, 3), torch.randn(8, 3)
    pred = _pred("cartesian", torch.zeros(8, 1, 25, 2), torch.eye(2).expand(8, 1, 25, 2, 2), lat=lat, lon=lon)
    expected = F.cross_entropy(lat, b.lat) + F.cross_entropy(lon, b.lon)
    assert maneuver_loss(pred, b).item() == pytest.approx(expected.item())
    assert maneuver_loss(replace(pred, lat_logits=None, lon_logits=None), b).item() == 0.0


def test_constant_velocity_extrapolates_exactly_and_has_finite_nll():
    b = random_batch(5, "polar", seed=4)
    hist_xy = torch.zeros(5, 16, 2)
    hist_xy[:, :, 0] = torch.arange(-15, 1) * 0.2 * 0.5  # 0.5 m/s lateral
    hist_xy[:, :, 1] = torch.arange(-15, 1) * 0.2 * 20.0  # 20 m/s
    b = replace(b, hist_xy=hist_xy)
    cv = create_model("cv")
    pred = cv(b, modes="all")
    t = torch.arange(1, 26) * 0.2
    assert pred.num_modes == 1 and pred.representation == "cartesian" and not cv.trainable
    assert torch.allclose(pred.mean[:, 0], torch.stack((0.5 * t, 20.0 * t), -1).expand(5, 25, 2), atol=1e-5)
    nll = nll_xy(pred, b)  # Cartesian prediction on a polar batch: uses fut_xy
    assert torch.isfinite(nll[b.fut_mask]).all()
    sig = pred.scale_tril[0, 0, :, 1, 1]
    assert (sig[1:] > sig[:-1]).all()  # σ grows with the horizon


# ---- numerical faults: degenerate scenes give finite losses and gradients for every registered model ------
# Scenes are tiny track tables (10 Hz, SI) turned into batches by the real pipeline
# (``Dataset.from_tracks`` → ``BatchAssembler``), so the features are what training would see:
# - ``lonely``: one vehicle on the road, no neighbour at all;
# - ``jam``: every vehicle standing still for the whole history and future (speed 0, heading
#   undefined, future displacement 0 so the polar target r = 0);
# - ``phi_jump``: a neighbour standing in the left lane abreast of the ego's position at t, its Δy
#   flipping sign every model step, so its polar angle jumps between +π and −π (a 2π jump) in the history;
# - ``huge``: the ``phi_jump`` scene moved to x = 1e5 m, y = 5e5 m (float32 rounding far from 0);
# - ``stacked``: a neighbour at the ego's exact position (r = 0 for a neighbour).
# Each model is checked with its default normalisation and with statistics computed on the scene
# itself (a constant channel in a jam must not divide by zero). A NaN loss stopping training: test_train.py.

LANE_W = 3.66
FRAMES = 90  # 9 s at 10 Hz: samples from frame 30 on, with a full 5 s future up to frame 39


def _table(vehicles: list[dict]) -> TrackTable:
    """Vehicles: dict(id, x (T,), y (T,), speed (T,), lane (T,)) over frames 0 … FRAMES-1."""
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("recording", "vehicle", "frame", "x", "y", "speed", "accel",
                                                         "lane", "length", "width", "vclass")}
    for v in vehicles:
        n = len(v["x"])
        cols["recording"].append(np.zeros(n, np.int32))
        cols["vehicle"].append(np.full(n, v["id"]))
        cols["frame"].append(np.arange(n))
        cols["x"].append(np.asarray(v["x"], float))
        cols["y"].append(np.asarray(v["y"], float))
        cols["speed"].append(np.broadcast_to(np.asarray(v["speed"], float), (n,)).copy())
        cols["accel"].append(np.gradient(cols["speed"][-1]) * 10 if n > 1 else np.zeros(n))
        cols["lane"].append(np.broadcast_to(np.asarray(v["lane"]), (n,)).astype(np.int16))
        cols["length"].append(np.full(n, 4.5))
        cols["width"].append(np.full(n, 1.8))
        cols["vclass"].append(np.full(n, 2, np.int8))
    rec = RecordingInfo(name="scene", source="test", location="us101", lane_roles=dict(US101_LANE_ROLES))
    return TrackTable.from_columns({k: np.concatenate(v) for k, v in cols.items()}, [rec]).sort()


def _moving(vid: int, lane: int, y0: float, speed: float, dx: float = 0.0, dy: np.ndarray | float = 0.0) -> dict:
    t = np.arange(FRAMES) / 10.0
    return {"id": vid, "x": (lane - 0.5) * LANE_W + dx + 0 * t, "y": y0 + speed * t + dy, "speed": speed, "lane": lane}


def scene(name: str) -> TrackTable:
    if name == "lonely":
        return _table([_moving(1, 2, 0.0, 15.0)])
    if name == "jam":
        return _table([_moving(i + 1, 1 + i % 3, 8.0 * (i // 3), 0.0) for i in range(6)])
    if name in ("phi_jump", "huge"):
        # a car standing in the left lane abreast of where the ego is at frame 35, its y jittering by
        # ±1 cm every frame: relative to O (the ego at t = frame 35) φ = ±π alternately
        flip = 0.01 * (-1.0) ** (np.arange(FRAMES) // 2)  # models see every 2nd frame
        vs = [_moving(1, 2, 0.0, 12.0), _moving(2, 1, 12.0 * 3.5, 0.0, dy=flip), _moving(3, 3, -20.0, 13.0)]
        if name == "huge":
            for v in vs:
                v["x"] = v["x"] + 1e5
                v["y"] = v["y"] + 5e5
        return _table(vs)
    if name == "stacked":
        return _table([_moving(1, 2, 0.0, 10.0), _moving(2, 2, 0.0, 10.0)])
    raise AssertionError(name)


SCENES = ("lonely", "jam", "phi_jump", "huge", "stacked")
_DATASETS: dict[str, Dataset] = {}


def scene_dataset(name: str) -> Dataset:
    if name not in _DATASETS:
        _DATASETS[name] = Dataset.from_tracks(scene(name))
    return _DATASETS[name]


def batch_for(model: torch.nn.Module, name: str):
    ds = scene_dataset(name)
    assert ds.num_samples > 0, name
    idx = np.arange(ds.num_samples, dtype=np.int64)
    if len(idx) > 48:  # keep every degenerate case (frame 35 of each vehicle) and a spread of the rest
        idx = np.unique(np.concatenate([idx[::len(idx) // 40 + 1], np.flatnonzero(ds.sample_keys()["frame"] == 35)]))
    return BatchAssembler(ds, feature_config_for(model))(idx)


def test_degenerate_scenes_are_what_they_claim():
    """The degenerate properties are really in the batches (else the tests below prove nothing)."""
    m = create_model("polar")
    b = batch_for(m, "lonely")
    assert not b.nbr_mask.any()
    b = batch_for(m, "jam")
    assert torch.all(b.ego_speed == 0) and torch.all(b.fut_xy == 0) and torch.all(b.hist_xy == 0)
    assert torch.isfinite(b.ego_heading).all()
    b = batch_for(m, "phi_jump")
    assert b.nbr_mask.any()
    phi = b.nbr_hist[..., 1][b.nbr_mask]  # (N, 16)
    assert (phi.diff(dim=-1).abs() > 6.0).any(), "no 2π jump in φ"
    b = batch_for(m, "stacked")
    r = b.nbr_hist[..., 0][b.nbr_mask]
    assert (r == 0).any()


def _finite_grads(model: torch.nn.Module) -> list[str]:
    return [n for n, p in model.named_parameters() if p.grad is not None and not torch.isfinite(p.grad).all()]


SMALL = {"embed_dim": 8, "enc_dim": 16, "dyn_dim": 8, "dec_dim": 16, "pos_embed_dim": 16, "mlp_dim": 32,
         "conv_dim": 16}  # small widths: the same arithmetic, a fraction of the CPU time


def small_model(name: str) -> torch.nn.Module:
    model = create_model(name)
    if not model.trainable:  # a kinematic baseline has no sizes
        return model
    return create_model(name, **{k: v for k, v in SMALL.items() if getattr(model.config, k) is not None})


@pytest.mark.parametrize("scene_name", SCENES)
@pytest.mark.parametrize("model_name", MODELS.names())
@pytest.mark.parametrize("stats", ["default", "scene"])
def test_degenerate_batches_give_finite_losses_and_gradients(model_name, scene_name, stats):
    torch.manual_seed(0)
    model = small_model(model_name)
    batch = batch_for(model, scene_name)
    if stats == "scene":
        mean, std = feature_stats(batch)
        assert torch.isfinite(mean).all() and torch.isfinite(std).all() and (std > 0).all()
        model.set_normalization(mean, std)
    for modes in ("true", "all"):
        pred = model(batch, modes=modes)
        nll = nll_xy(pred, batch)  # (B, 25) nats, NaN only where masked
        valid = batch.fut_mask
        assert torch.isfinite(nll[valid]).all(), f"{model_name}/{scene_name}/{modes}: nll_xy not finite"
        assert torch.isnan(nll[~valid]).all()
    if not getattr(model, "trainable", True):
        return
    model.train()
    pred = model(batch, modes="true")
    parts = {"mse": mse_loss(pred, batch), "nll": nll_loss(pred, batch),
             "maneuver": maneuver_loss(pred, batch)}
    for k, v in parts.items():
        assert torch.isfinite(v), f"{model_name}/{scene_name}: {k} loss {v}"
    sum(parts.values()).backward()
    assert not _finite_grads(model), f"{model_name}/{scene_name}: non-finite gradients in {_finite_grads(model)}"
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.parameters())
