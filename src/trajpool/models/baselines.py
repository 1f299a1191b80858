"""Constant velocity (kinematic, no learning): the floor every learned model must beat."""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from trajpool.constants import FUT_LEN, MODEL_DT
from trajpool.data.batch_types import Batch
from trajpool.models.normalization import check_stats
from trajpool.models.prediction import Prediction


def constant_velocity_xy(hist_xy: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """(B, 16, 2) history (Cartesian m) → (B, T, 2) positions at times ``t`` (T,) s, extrapolating the
    velocity between the last two history points (0.2 s apart)."""
    last = hist_xy[:, -1, :]  # (B, 2)
    vel = (last - hist_xy[:, -2, :]) / MODEL_DT  # (B, 2) m/s
    return last.unsqueeze(1) + vel.unsqueeze(1) * t.to(hist_xy.dtype).view(1, -1, 1)


class ConstantVelocity(nn.Module):
    """Extrapolates the velocity between the last two points of ``batch.hist_xy`` (Cartesian metres,
    0.2 s apart) over the 25 future steps. To make its NLL defined it outputs an axis-aligned Gaussian
    with σ(t) = sigma0 + sigma_rate · t per axis (m, m/s; t in s): fixed, not fitted. No parameters."""

    trainable = False
    maneuvers = False
    representation = "cartesian"
    output_dim = 2
    input_dim = 2

    def __init__(self, name: str = "cv", neighbourhood: str = "distance",
                 sigma0: list[float] | tuple[float, float] = (0.1, 0.2),
                 sigma_rate: list[float] | tuple[float, float] = (0.25, 1.0)) -> None:
        super().__init__()
        self.name = name
        self.neighbourhood = neighbourhood
        self.config: dict[str, Any] = {}
        t = torch.arange(1, FUT_LEN + 1, dtype=torch.float32) * MODEL_DT  # (25,) s
        sigma = torch.tensor(sigma0).view(1, 2) + torch.tensor(sigma_rate).view(1, 2) * t.view(-1, 1)
        if (sigma <= 0).any():
            raise ValueError("constant-velocity σ must be positive at every step")
        self.register_buffer("t", t)
        self.register_buffer("sigma", sigma)  # (25, 2) m
        self.register_buffer("in_mean", torch.zeros(2))
        self.register_buffer("in_std", torch.ones(2))

    def set_normalization(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Accepted for interface uniformity; CV does not use it."""
        mean, std = check_stats(mean, std, int(self.in_mean.numel()))
        self.in_mean.copy_(mean)
        self.in_std.copy_(std)

    def forward(self, batch: Batch, modes: str = "true") -> Prediction:
        if modes not in ("true", "all"):
            raise ValueError(f"modes must be one of ('true', 'all'), got {modes!r}")
        mean = constant_velocity_xy(batch.hist_xy, self.t)  # (B, 25, 2)
        b = mean.shape[0]
        tril = torch.diag_embed(self.sigma).to(mean.dtype).expand(b, -1, -1, -1)  # (B, 25, 2, 2)
        return Prediction("cartesian", mean.unsqueeze(1), tril.unsqueeze(1), mean.new_zeros(b, 1))
