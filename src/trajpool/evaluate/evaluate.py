"""Deterministic evaluation of a model over a whole split (SPEC §7), in fixed order, no sampling.

``evaluate_model`` returns the JSON object of issue 5:
``{"model", "horizon", "split", "stride", "subsets": {"overall"|"keep"|"merge"|"left"|"right":
{"n", "rmse": [5], "nll": [5], "ade", "fde", "min_ade", "min_fde"}}, "maneuver_accuracy", "confusion"}``.
All models are decoded with ``modes="all"`` (9 maneuver combinations when the model has the maneuver
module): the point prediction is the mean of the most probable mode, the NLL the full mixture
(``models.losses.nll_xy``: Cartesian metres, Jacobian for polar outputs), minADE/minFDE over the modes.
"""

from __future__ import annotations

import logging
from contextlib import nullcontext
from dataclasses import fields
from typing import Any, Callable

import numpy as np
import torch

from trajpool.evaluate.metrics import HORIZONS, SubsetSums, summarise

log = logging.getLogger(__name__)

FEATURE_KEYS = ("representation", "neighbourhood", "angle_encoding", "vr", "d_lat", "d_lon")


def feature_config_for(model: torch.nn.Module, stored: dict[str, Any] | None = None):
    """The ``FeatureConfig`` a model was trained with: the stored one (run checkpoint) when present,
    else the model's representation / neighbourhood and the defaults for the rest."""
    from trajpool.data.batch import FeatureConfig

    valid = {f.name for f in fields(FeatureConfig)}
    kwargs: dict[str, Any] = {}
    cfg = getattr(model, "config", {}) or {}
    for key in ("angle_encoding", "vr", "d_lat", "d_lon"):
        if key in cfg and key in valid:
            kwargs[key] = cfg[key]
    kwargs.update({k: v for k, v in (stored or {}).items() if k in valid})
    kwargs["representation"] = model.representation
    kwargs["neighbourhood"] = model.neighbourhood
    return FeatureConfig(**kwargs)


def autocast(device: torch.device, amp: bool):
    """bfloat16 autocast on CUDA when ``amp``; a no-op elsewhere."""
    if amp and device.type == "cuda":
        return torch.autocast(device_type="cuda", dtype=torch.bfloat16)
    return nullcontext()


def batches(indices: np.ndarray, batch_size: int):
    """Consecutive chunks of ``indices`` (the last one may be short)."""
    for start in range(0, len(indices), batch_size):
        yield indices[start:start + batch_size]


@torch.no_grad()
def accumulate(model: torch.nn.Module, assembler: Callable, indices: np.ndarray, *, batch_size: int = 512,
               device: torch.device | str = "cpu", amp: bool = False,
               loss_fn: Callable | None = None) -> tuple[SubsetSums, float, int]:
    """One pass over ``indices`` in order: metric sums, and Σ of ``loss_fn(model, batch)`` × batch size.

    ``loss_fn`` (optional) computes the training loss (``modes="true"``) for validation.
    """
    from trajpool.models.losses import nll_xy

    device = torch.device(device)
    was_training = model.training
    model.eval()
    sums, loss_sum, n = SubsetSums(), 0.0, 0
    try:
        for chunk in batches(np.asarray(indices, dtype=np.int64), batch_size):
            batch = assembler(chunk).to(device)
            with autocast(device, amp):
                pred = model(batch, modes="all")
                loss = loss_fn(model, batch) if loss_fn is not None else None
            pred = _float(pred)
            lat_pred = pred.lat_logits.argmax(-1) if pred.lat_logits is not None else None
            lon_pred = pred.lon_logits.argmax(-1) if pred.lon_logits is not None else None
            sums.add(point_xy=pred.point_xy.float(), modes_xy=pred.mean_xy.float(),
                     nll=nll_xy(pred, batch).float(), fut_xy=batch.fut_xy.float(), fut_mask=batch.fut_mask,
                     cls=batch.cls, lat=batch.lat, lon=batch.lon, lat_pred=lat_pred, lon_pred=lon_pred)
            if loss is not None:
                loss_sum += float(loss) * len(chunk)
            n += len(chunk)
    finally:
        model.train(was_training)
    return sums, loss_sum, n


def _float(pred):
    """A Prediction with float32 tensors (after autocast); unchanged when already float32."""
    from dataclasses import replace

    changes = {f.name: getattr(pred, f.name).float() for f in fields(pred)
               if isinstance(getattr(pred, f.name), torch.Tensor) and getattr(pred, f.name).is_floating_point()
               and getattr(pred, f.name).dtype != torch.float32}
    return replace(pred, **changes) if changes else pred


def evaluate_model(model: torch.nn.Module, dataset, split: str = "test", horizon: str = "deo", *,
                   stride: int = 1, batch_size: int = 512, device: torch.device | str = "cpu",
                   amp: bool = False, feature_config=None) -> dict[str, Any]:
    """Metrics of ``model`` on every ``stride``-th sample of ``split`` (issue 5's JSON object)."""
    from trajpool.data.batch import BatchAssembler

    if horizon not in HORIZONS:
        raise ValueError(f"unknown horizon {horizon!r}; valid: {', '.join(HORIZONS)}")
    fc = feature_config if feature_config is not None else feature_config_for(model)
    indices = dataset.split_indices(split, stride)
    log.info("evaluating %s on %d %s samples (stride %d)", getattr(model, "name", "model"), len(indices),
             split, stride)
    model = model.to(device)
    sums, _, _ = accumulate(model, BatchAssembler(dataset, fc), indices, batch_size=batch_size,
                            device=device, amp=amp)
    out = {"model": str(getattr(model, "name", type(model).__name__)), "horizon": horizon, "split": split,
           "stride": int(stride)}
    out.update(summarise(sums, horizon))
    out["maneuvers"] = bool(getattr(model, "maneuvers", False))
    out["representation"] = model.representation
    out["neighbourhood"] = model.neighbourhood
    return out
