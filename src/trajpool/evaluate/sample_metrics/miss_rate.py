"""Miss rate: the share of samples whose *best* mode ends more than a threshold from the truth.

The common multimodal companion of minFDE (e.g. MR@2 m): a sample is missed when every mode's final
displacement, at the sample's last valid future step, exceeds ``threshold_m``. 1.0 missed, 0.0 hit,
NaN for a sample without a valid future step.
"""

from __future__ import annotations

import torch

from trajpool.data.batch_types import Batch
from trajpool.evaluate.metrics import ade_fde, displacement
from trajpool.models.prediction import Prediction


def miss_rate(pred: Prediction, batch: Batch, threshold_m: float = 2.0) -> torch.Tensor:
    """(B,) 1.0 where min over modes of the final displacement > ``threshold_m``, NaN without future."""
    fut = batch.fut_xy.to(pred.mean.dtype)
    _, fde, valid = ade_fde(displacement(pred.mean_xy, fut.unsqueeze(1)), batch.fut_mask)  # (B, M)
    missed = (fde.min(dim=1).values > threshold_m).to(fut.dtype)
    return torch.where(valid, missed, torch.full_like(missed, float("nan")))


def miss_rate_2m(pred: Prediction, batch: Batch) -> torch.Tensor:
    return miss_rate(pred, batch, 2.0)
