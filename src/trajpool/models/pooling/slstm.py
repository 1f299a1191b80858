"""S-LSTM social pooling (Alahi et al.): FC per cell, zero-pad 13 → 16 rows, SUM pool (4, 3) → 256."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from trajpool.constants import GRID_ROWS
from trajpool.models.pooling.base import Pooling, PoolingInput
from trajpool.models.pooling.grid import social_tensor

POOL_ROWS = 4  # SUM-pool kernel (4, 3): 16 padded rows → 4 row groups, all 3 lanes summed


class SocialPooling(Pooling):
    """``cell_fc``: a Linear(H → H) + LeakyReLU(0.1) on each occupied cell's hidden state (the paper;
    the reference code omitted it). It is applied to the neighbours before the scatter, so empty cells
    stay exactly zero. Output (B, H · 4) = 256 for H = 64, then LeakyReLU(0.1)."""

    def __init__(self, hidden_dim: int, pos_dim: int, cell_fc: bool = True) -> None:
        super().__init__()
        self.cell_fc = nn.Linear(hidden_dim, hidden_dim) if cell_fc else None
        self.out_dim = hidden_dim * POOL_ROWS

    def forward(self, inp: PoolingInput) -> torch.Tensor:
        h = inp.nbr_h
        if self.cell_fc is not None:
            h = F.leaky_relu(self.cell_fc(h), 0.1)
        grid = social_tensor(h, inp.nbr_mask, inp.nbr_cell)  # (B, 3, 13, H)
        b, cols, rows, c = grid.shape
        padded = F.pad(grid, (0, 0, 0, POOL_ROWS * POOL_ROWS - GRID_ROWS))  # (B, 3, 16, H)
        pooled = padded.view(b, cols, POOL_ROWS, POOL_ROWS, c).sum(dim=(1, 3))  # (B, 4, H)
        return F.leaky_relu(pooled.transpose(1, 2).reshape(b, -1), 0.1)  # (B, H*4), channel-major
