"""Input feature statistics: models normalise their inputs inside ``forward`` with these.

The statistics are per channel over the ego history points and the *valid* neighbour history points
(padded neighbours are zeros and would bias both), computed on a training batch (or several, see
``merge_stats``). They travel with the model as buffers, so a checkpoint carries the normalisation it
was trained with. Outputs are never normalised: they are in the physical units of the representation.
"""

from __future__ import annotations

import torch

from trajpool.data.batch_types import Batch

MIN_STD = 1e-3  # a constant channel (e.g. a synthetic set with no lateral motion) must not blow up


def feature_stats(batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
    """(mean (F,), std (F,)) of ``batch.hist`` and the valid rows of ``batch.nbr_hist``, float32."""
    feats = batch.hist.reshape(-1, batch.hist.shape[-1]).double()
    nbr = batch.nbr_hist[batch.nbr_mask]  # (N, 16, F)
    if nbr.numel():
        feats = torch.cat((feats, nbr.reshape(-1, feats.shape[-1]).double()), dim=0)
    mean = feats.mean(dim=0)
    std = feats.std(dim=0, unbiased=False).clamp_min(MIN_STD) if feats.shape[0] > 1 else torch.ones_like(mean)
    return mean.float(), std.float()


def check_stats(mean: torch.Tensor, std: torch.Tensor, num_features: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Validate shapes/values of normalisation statistics; returns them as float32 (F,) tensors."""
    mean = torch.as_tensor(mean, dtype=torch.float32).reshape(-1)
    std = torch.as_tensor(std, dtype=torch.float32).reshape(-1)
    if mean.shape != (num_features,) or std.shape != (num_features,):
        raise ValueError(f"normalisation statistics must have shape ({num_features},); "
                         f"got mean {tuple(mean.shape)}, std {tuple(std.shape)}")
    if not (torch.isfinite(mean).all() and torch.isfinite(std).all()) or (std <= 0).any():
        raise ValueError("normalisation statistics must be finite with std > 0")
    return mean, std
