"""Training losses and the per-step Cartesian NLL used by the evaluation (docs/reference.md §6, §7).

All masked: a future step with ``fut_mask`` False contributes nothing (and never a NaN). Means are
over valid steps. Model space means the prediction's own representation ((x, y) m, (r m, φ rad) or
(r, φ, Vr m/s)); angle differences are wrapped to (-π, π] so a target at φ ≈ ±π is not 2π away
(``Representation.align``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from trajpool.data.batch_types import Batch
from trajpool.features.representations import cart_to_polar, representation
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


def _align(target: torch.Tensor, mean: torch.Tensor, rep: str) -> torch.Tensor:
    """Broadcast target (B, 25, D) against mean (B, M, 25, D); φ made the nearest branch to μ_φ."""
    return representation(rep).align(target.unsqueeze(1), mean)


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``values`` (B, …) over the ``mask``ed elements."""
    values = torch.where(mask, values, torch.zeros_like(values))
    return values.sum() / mask.sum().clamp_min(1)


def mse_loss(pred: Prediction, batch: Batch) -> torch.Tensor:
    """Masked MSE of the position channels of mode 0 in the prediction's own space (mean over valid
    steps and the two channels, as Deo's maskedMSE)."""
    mean = pred.mean[:, :1, :, :2]
    tgt = _align(_target(pred, batch, 2), mean, pred.representation)
    sq = ((mean - tgt) ** 2).sum(-1).squeeze(1) / 2.0  # (B, 25)
    return _masked_mean(sq, batch.fut_mask)


def nll_loss(pred: Prediction, batch: Batch) -> torch.Tensor:
    """Masked NLL (nats) of the full target in model space under the mixture of the modes present."""
    tgt = _align(_target(pred, batch), pred.mean, pred.representation)
    comp = dist.log_prob(tgt, pred.mean, pred.scale_tril)  # (B, M, 25)
    nll = -dist.mixture_log_prob(comp, pred.log_weights)  # (B, 25)
    return _masked_mean(nll, batch.fut_mask)


def maneuver_loss(pred: Prediction, batch: Batch) -> torch.Tensor:
    """Cross-entropy of the lateral plus the longitudinal head; 0 for a model without them."""
    if pred.lat_logits is None or pred.lon_logits is None:
        return pred.mean.new_zeros(())
    return F.cross_entropy(pred.lat_logits, batch.lat) + F.cross_entropy(pred.lon_logits, batch.lon)


def nll_xy(pred: Prediction, batch: Batch) -> torch.Tensor:
    """(B, 25) per-step mixture NLL of the true Cartesian position, nats with the density in metres.

    The position marginal of each component is its top-left 2×2 block (exact for Gaussians; for
    Polar-Vr this marginalises Vr); for polar outputs log p_xy = log p_rφ − log r at the TRUE position.
    NaN where the step is masked.
    """
    mean, tril = dist.marginal(pred.mean, pred.scale_tril, 2)
    tgt = _target(pred, batch, 2)
    comp = dist.log_prob(_align(tgt, mean, pred.representation), mean, tril)  # (B, M, 25)
    log_p = dist.mixture_log_prob(comp, pred.log_weights) + representation(pred.representation).log_jacobian_xy(tgt)
    return torch.where(batch.fut_mask, -log_p, torch.full_like(log_p, float("nan")))
