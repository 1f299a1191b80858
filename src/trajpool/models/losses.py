"""Training losses and the per-step Cartesian NLL used by the evaluation (SPEC §6, §7).

All masked: a future step with ``fut_mask`` False contributes nothing (and never a NaN). Means are
over valid steps. Every training loss takes an optional per-sample ``weight`` (B,) (the lane-change
oversampling's inverse sampling rates, beyond the paper): the mean becomes the weighted mean
Σ w·loss / Σ w over the same elements, the convention of ``F.cross_entropy(weight=…)``; without it
the value is exactly the unweighted mean. Model space means the prediction's own representation
((x, y) m, (r m, φ rad) or (r, φ, Vr m/s)); angle differences are wrapped to (-π, π] so a target
at φ ≈ ±π is not 2π away.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from trajpool.data.batch_types import Batch
from trajpool.features import cart_to_polar, log_jacobian_xy, wrap_angle
from trajpool.models import distributions as dist
from trajpool.models.prediction import Prediction


def _target(pred: Prediction, batch: Batch, dims: int | None = None) -> torch.Tensor:
    """(B, 25, D) the true future in the prediction's space (first ``dims`` channels)."""
    if pred.representation == batch.representation:
        tgt = batch.fut
    elif pred.representation == "cartesian":
        tgt = batch.fut_xy
    elif dims is not None and dims <= 2:
        tgt = cart_to_polar(batch.fut_xy)
    else:
        raise ValueError(f"a {pred.representation} prediction needs a {pred.representation} batch, "
                         f"got {batch.representation}")
    return tgt[..., :dims] if dims is not None else tgt


def _align(target: torch.Tensor, mean: torch.Tensor, representation: str) -> torch.Tensor:
    """Broadcast target (B, 1, 25, D) against mean (B, M, 25, D); φ made the nearest branch to μ_φ."""
    target = target.unsqueeze(1)
    if representation == "cartesian":
        return target
    phi = mean[..., 1] + wrap_angle(target[..., 1] - mean[..., 1])
    return torch.cat((target[..., :1].expand_as(phi.unsqueeze(-1)), phi.unsqueeze(-1),
                      target[..., 2:].expand(*phi.shape, target.shape[-1] - 2)), dim=-1)


def _masked_mean(values: torch.Tensor, mask: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
    """Mean of ``values`` (B, …) over the ``mask``ed elements; with ``weight`` (B,) the weighted mean
    Σ w·v / Σ w over them (each element weighs its sample's weight)."""
    values = torch.where(mask, values, torch.zeros_like(values))
    if weight is None:
        return values.sum() / mask.sum().clamp_min(1)
    w = weight.to(values.dtype).reshape(-1, *([1] * (values.dim() - 1))) * mask
    return (values * w).sum() / w.sum().clamp_min(torch.finfo(w.dtype).tiny)


MSE_SPACES = ("model", "cartesian")


def mse_loss(pred: Prediction, batch: Batch, weight: torch.Tensor | None = None,
             space: str = "model") -> torch.Tensor:
    """Masked MSE of the position channels of mode 0 (mean over valid steps and the two channels, as
    Deo's maskedMSE); ``weight`` (B,) per-sample weights (see the module docstring). ``space``: "model"
    (the paper: the prediction's own space, (r, φ) for the polar models) or "cartesian" (metres after
    converting the prediction, the space of the evaluation; the same for a Cartesian model)."""
    if space not in MSE_SPACES:
        raise ValueError(f"unknown MSE space {space!r}; valid: {', '.join(MSE_SPACES)}")
    if space == "cartesian":
        sq = ((pred.mean_xy[:, 0] - batch.fut_xy) ** 2).sum(-1) / 2.0  # (B, 25)
        return _masked_mean(sq, batch.fut_mask, weight)
    mean = pred.mean[:, :1, :, :2]
    tgt = _align(_target(pred, batch, 2), mean, pred.representation)
    sq = ((mean - tgt) ** 2).sum(-1).squeeze(1) / 2.0  # (B, 25)
    return _masked_mean(sq, batch.fut_mask, weight)


def nll_loss(pred: Prediction, batch: Batch, weight: torch.Tensor | None = None) -> torch.Tensor:
    """Masked NLL (nats) of the full target in model space under the mixture of the modes present;
    ``weight`` (B,) per-sample weights."""
    tgt = _align(_target(pred, batch), pred.mean, pred.representation)
    comp = dist.log_prob(tgt, pred.mean, pred.scale_tril)  # (B, M, 25)
    nll = -dist.mixture_log_prob(comp, pred.log_weights)  # (B, 25)
    return _masked_mean(nll, batch.fut_mask, weight)


MANEUVER_LOSSES = ("ce", "weighted", "focal")


def maneuver_loss(pred: Prediction, batch: Batch, weight: torch.Tensor | None = None, *, kind: str = "ce",
                  class_weights: tuple[Sequence[float], Sequence[float]] | None = None,
                  gamma: float = 2.0) -> torch.Tensor:
    """Cross-entropy of the lateral plus the longitudinal head; 0 for a model without them.

    ``kind``: "ce" (the paper), "weighted" (needs ``class_weights`` = (lat (3,), lon (3,)), e.g.
    ``inverse_frequency_weights``: the rare lane changes count as much as the many keeps) or "focal"
    (−(1 − p_t)^γ log p_t: confidently right samples, mostly *keep*, fade out; γ = 0 is "ce"; class
    weights, when given, apply to it too). Both beyond the paper. ``weight`` (B,): per-sample
    weights, multiplied with the class weights; each head's loss is Σ w·loss / Σ w, the mean
    ``F.cross_entropy(weight=…)`` takes.
    """
    if pred.lat_logits is None or pred.lon_logits is None:
        return pred.mean.new_zeros(())
    if kind not in MANEUVER_LOSSES:
        raise ValueError(f"unknown maneuver loss {kind!r}; valid: {', '.join(MANEUVER_LOSSES)}")
    if kind == "weighted" and class_weights is None:
        raise ValueError('maneuver loss "weighted" needs class_weights (lat, lon)')
    if kind == "ce" and weight is None and class_weights is None:  # the paper's loss, as it always was
        return F.cross_entropy(pred.lat_logits, batch.lat) + F.cross_entropy(pred.lon_logits, batch.lon)
    cw = class_weights if class_weights is not None else (None, None)
    return (_head_loss(pred.lat_logits, batch.lat, weight, cw[0], kind, gamma)
            + _head_loss(pred.lon_logits, batch.lon, weight, cw[1], kind, gamma))


def _head_loss(logits: torch.Tensor, target: torch.Tensor, weight: torch.Tensor | None,
               class_weights: Sequence[float] | None, kind: str, gamma: float) -> torch.Tensor:
    """One head's (focal) cross-entropy, the weighted mean over the batch (class × sample weights)."""
    logp = torch.log_softmax(logits.float(), dim=-1).gather(-1, target.unsqueeze(-1)).squeeze(-1)  # (B,) log p_t
    # 1 − p_t floored away from 0: d(x^γ)/dx is infinite at 0 for γ < 1 (a NaN gradient otherwise)
    loss = -logp if kind != "focal" else -((1.0 - logp.exp()).clamp_min(1e-12) ** gamma) * logp
    w = torch.ones_like(loss) if weight is None else weight.to(loss.dtype)
    if class_weights is not None:
        w = w * torch.as_tensor(class_weights, dtype=loss.dtype, device=loss.device)[target]
    return (w * loss).sum() / w.sum().clamp_min(torch.finfo(w.dtype).tiny)


def inverse_frequency_weights(counts: Sequence[float] | np.ndarray) -> list[float]:
    """Class weights ∝ 1 / class frequency from the training split's (expected) label counts,
    normalised so that the weighted mean weight over the training samples is 1 (Σ n_c·w_c = Σ n_c):
    every present class then carries the same total weight. A class absent from the counts gets the
    largest present weight (it is at least as rare; it can still occur in validation)."""
    n = np.asarray(counts, dtype=np.float64)
    present = n > 0
    if not present.any():
        return [1.0] * len(n)
    w = np.zeros_like(n)
    w[present] = n.sum() / (present.sum() * n[present])
    w[~present] = w[present].max()
    return [float(v) for v in w]


def nll_xy(pred: Prediction, batch: Batch) -> torch.Tensor:
    """(B, 25) per-step mixture NLL of the true Cartesian position, nats with the density in metres.

    The position marginal of each component is its top-left 2×2 block (exact for Gaussians; for
    Polar-Vr this marginalises Vr); for polar outputs log p_xy = log p_rφ − log r at the TRUE position.
    NaN where the step is masked.
    """
    mean, tril = dist.marginal(pred.mean, pred.scale_tril, 2)
    tgt = _target(pred, batch, 2)
    comp = dist.log_prob(_align(tgt, mean, pred.representation), mean, tril)  # (B, M, 25)
    log_p = dist.mixture_log_prob(comp, pred.log_weights) + log_jacobian_xy(tgt, pred.representation)
    return torch.where(batch.fut_mask, -log_p, torch.full_like(log_p, float("nan")))
