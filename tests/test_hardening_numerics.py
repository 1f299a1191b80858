"""Numerical faults: degenerate scenes give finite losses and gradients for every registered model.

Scenes are tiny track tables (10 Hz, SI) turned into batches by the real pipeline
(``Dataset.from_tracks`` → ``BatchAssembler``), so the features are what training would see:

- ``lonely``: one vehicle on the road, no neighbour at all;
- ``jam``: every vehicle standing still for the whole history and future (speed 0, heading
  undefined, future displacement 0 so the polar target r = 0);
- ``phi_jump``: a neighbour standing in the left lane abreast of the ego's position at t, its Δy
  flipping sign every model step, so its polar angle jumps between +π and −π (a 2π jump) in the history;
- ``huge``: the ``phi_jump`` scene moved to x = 1e5 m, y = 5e5 m (float32 rounding far from 0);
- ``stacked``: a neighbour at the ego's exact position (r = 0 for a neighbour).

Each model is checked with its default normalisation and with statistics computed on the scene
itself (a constant channel in a jam must not divide by zero). Also: a NaN loss stops training with a
message naming the step and the batch's sample indices, and no checkpoint is written after it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from trajpool.data.batch import BatchAssembler
from trajpool.data.store import Dataset
from trajpool.data.tracks import US101_LANE_ROLES, RecordingInfo, TrackTable
from trajpool.evaluate.evaluate import feature_config_for
from trajpool.models import MODELS, create_model, losses
from trajpool.models.normalization import feature_stats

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


def dataset(name: str) -> Dataset:
    if name not in _DATASETS:
        _DATASETS[name] = Dataset.from_tracks(scene(name))
    return _DATASETS[name]


def batch_for(model: torch.nn.Module, name: str):
    ds = dataset(name)
    assert ds.num_samples > 0, name
    idx = np.arange(ds.num_samples, dtype=np.int64)
    if len(idx) > 48:  # keep every degenerate case (frame 35 of each vehicle) and a spread of the rest
        idx = np.unique(np.concatenate([idx[::len(idx) // 40 + 1], np.flatnonzero(ds.sample_keys()["frame"] == 35)]))
    return BatchAssembler(ds, feature_config_for(model))(idx)


def test_scenes_are_what_they_claim():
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
    cfg = create_model(name).config
    return create_model(name, **{k: v for k, v in SMALL.items() if k in cfg})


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
        nll = losses.nll_xy(pred, batch)  # (B, 25) nats, NaN only where masked
        valid = batch.fut_mask
        assert torch.isfinite(nll[valid]).all(), f"{model_name}/{scene_name}/{modes}: nll_xy not finite"
        assert torch.isnan(nll[~valid]).all()
    if not getattr(model, "trainable", True):
        return
    model.train()
    pred = model(batch, modes="true")
    parts = {"mse": losses.mse_loss(pred, batch), "nll": losses.nll_loss(pred, batch),
             "maneuver": losses.maneuver_loss(pred, batch)}
    for k, v in parts.items():
        assert torch.isfinite(v), f"{model_name}/{scene_name}: {k} loss {v}"
    sum(parts.values()).backward()
    assert not _finite_grads(model), f"{model_name}/{scene_name}: non-finite gradients in {_finite_grads(model)}"
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.parameters())


# ---- a NaN loss stops training, naming the batch, without writing a NaN checkpoint -----------------------

def test_nan_loss_stops_training_naming_the_batch(tmp_path: Path, monkeypatch):
    from train_data import make_dataset

    from trajpool.errors import TrajpoolError
    from trajpool.train import loop
    from trajpool.train.config import TrainConfig

    data = make_dataset(tmp_path / "data", per_lane=3, frames=200)
    real = loop.phase_loss
    calls = {"n": 0, "index": None}

    def poisoned(model, batch, phase, weight):
        calls["n"] += 1
        loss = real(model, batch, phase, weight)
        if calls["n"] == 3:  # the third training step: a NaN, as from a corrupt sample
            calls["index"] = batch.index.tolist()
            return loss * float("nan")
        return loss

    monkeypatch.setattr(loop, "phase_loss", poisoned)
    cfg = TrainConfig(data=str(data), model="vlstm", out=str(tmp_path / "run"), batch_size=8, mse_epochs=1,
                      nll_epochs=0, max_steps=20, log_every=1, prefetch=False, threads=1,
                      model_args={"enc_dim": 16, "dec_dim": 16} if "enc_dim" in create_model("vlstm").config else {})
    with pytest.raises(TrajpoolError) as info:
        loop.train(cfg)
    msg = str(info.value)
    assert "step 3" in msg and "nan" in msg.lower()
    assert str(calls["index"][0]) in msg, msg  # the sample indices of the batch are named
    for ck in (tmp_path / "run").glob("*.pt"):
        from trajpool.train.checkpoint import load_checkpoint

        state = load_checkpoint(ck)["model"]["state_dict"]
        assert all(torch.isfinite(v).all() for v in state.values() if v.is_floating_point()), ck
