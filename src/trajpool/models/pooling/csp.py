"""Convolutional social pooling (Deo & Trivedi 2018): social tensor → conv 3×3 → conv (3,1) → max pool."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from trajpool.constants import GRID_COLS, GRID_ROWS
from trajpool.models.pooling.base import Pooling, PoolingInput
from trajpool.models.pooling.grid import social_tensor


class ConvSocialPooling(Pooling):
    """(B, H, 13, 3) → Conv2d(H→64, 3×3) → Conv2d(64→16, (3,1)) (LeakyReLU 0.1 after each) →
    MaxPool2d((2,1), padding (1,0)) → (B, 16 × 5) = 80.

    The parameters are the two ``nn.Conv2d``'s (checkpoints keep their names), but the convolutions
    run as matrix products over row windows: the first kernel spans all 3 lanes, so each output row
    is one product of the 3 input rows × 3 lanes × H channels, and the grid, laid out rows first, has
    those 3·3·H numbers side by side (``Tensor.unfold``). Why: on CPU oneDNN's convolutions on an 11 × 1
    output are slow; the pooling's forward and backward took 19.8 → 13.4 ms at batch 128 and 156 → 96 ms
    at 1024 (2 threads, AMD EPYC). The numbers are those of ``F.conv2d`` (tested)."""

    def __init__(self, hidden_dim: int, pos_dim: int, conv_dim: int = 64, out_channels: int = 16) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(hidden_dim, conv_dim, 3)
        self.conv2 = nn.Conv2d(conv_dim, out_channels, (3, 1))
        self.out_dim = out_channels * 5

    def forward(self, inp: PoolingInput) -> torch.Tensor:
        grid = social_tensor(inp.nbr_h, inp.nbr_mask, inp.nbr_cell, rows_first=True)  # (B, 13, 3, H)
        b = grid.shape[0]
        w1 = self.conv1.weight  # (64, H, 3 rows, 3 lanes)
        rows = grid.reshape(b, GRID_ROWS, GRID_COLS * grid.shape[3])  # (B, 13, [lane, channel])
        win = rows.unfold(1, w1.shape[2], 1)  # (B, 11, [lane, channel], row offset)
        k1 = w1.permute(0, 3, 1, 2).reshape(w1.shape[0], -1)  # (64, [lane, channel, row offset])
        x = F.leaky_relu(F.linear(win.reshape(b, win.shape[1], -1), k1, self.conv1.bias), 0.1)  # (B, 11, 64)
        w2 = self.conv2.weight  # (16, 64, 3, 1)
        win2 = x.unfold(1, w2.shape[2], 1)  # (B, 9, 64, 3)
        x = F.leaky_relu(F.linear(win2.reshape(b, win2.shape[1], -1), w2.reshape(w2.shape[0], -1),
                                  self.conv2.bias), 0.1)  # (B, 9, 16)
        x = F.max_pool1d(x.transpose(1, 2), 2, padding=1)  # (B, 16, 5)
        return x.flatten(1)  # channel-major, as Deo's (B, 16, 5, 1).flatten
