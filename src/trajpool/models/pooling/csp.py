"""Convolutional social pooling (Deo & Trivedi 2018): social tensor → conv 3×3 → conv (3,1) → max pool."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from trajpool.models.pooling.base import Pooling, PoolingInput
from trajpool.models.pooling.grid import social_tensor


class ConvSocialPooling(Pooling):
    """(B, H, 13, 3) → Conv2d(H→64, 3×3) → Conv2d(64→16, (3,1)) (LeakyReLU 0.1 after each) →
    MaxPool2d((2,1), padding (1,0)) → (B, 16 × 5) = 80."""

    def __init__(self, hidden_dim: int, pos_dim: int, conv_dim: int = 64, out_channels: int = 16) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(hidden_dim, conv_dim, 3)
        self.conv2 = nn.Conv2d(conv_dim, out_channels, (3, 1))
        self.out_dim = out_channels * 5

    def forward(self, inp: PoolingInput) -> torch.Tensor:
        grid = social_tensor(inp.nbr_h, inp.nbr_mask, inp.nbr_cell)  # (B, 3, 13, H)
        x = grid.permute(0, 3, 2, 1)  # (B, H, 13 rows, 3 lanes), as Deo's soc_enc
        x = F.leaky_relu(self.conv1(x), 0.1)  # (B, 64, 11, 1)
        x = F.leaky_relu(self.conv2(x), 0.1)  # (B, 16, 9, 1)
        x = F.max_pool2d(x, (2, 1), padding=(1, 0))  # (B, 16, 5, 1)
        return x.flatten(1)
