"""No pooling (V-LSTM baseline): a zero-width vector, and the encoder skips the neighbours."""

from __future__ import annotations

import torch

from trajpool.models.pooling.base import Pooling, PoolingInput


class NoPooling(Pooling):
    uses_neighbours = False

    def __init__(self, hidden_dim: int, pos_dim: int) -> None:
        super().__init__()
        self.out_dim = 0

    def forward(self, inp: PoolingInput) -> torch.Tensor:
        return inp.nbr_h.new_zeros(inp.nbr_mask.shape[0], 0)
