"""S-GAN pooling (Gupta et al.), also Polar and Polar-Vr pooling: relative position at t embedded,
concatenated with the hidden state, MLP 256 + LeakyReLU, element-wise max over the neighbours.

Which coordinates the relative position is in is decided by the model's representation: (Δx, Δy)
for S-GAN, (r, φ) for Polar, (r, φ, Vr) for Polar-Vr (docs/reference.md §5). Permutation invariant over
neighbours by construction (a masked max), zeros for a sample with no neighbour.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from trajpool.models.pooling.base import Pooling, PoolingInput


class MaxPooling(Pooling):
    def __init__(self, hidden_dim: int, pos_dim: int, pos_embed_dim: int = 64, mlp_dim: int = 256) -> None:
        super().__init__()
        self.pos_embed = nn.Linear(pos_dim, pos_embed_dim)
        self.mlp = nn.Linear(pos_embed_dim + hidden_dim, mlp_dim)
        self.out_dim = mlp_dim

    def forward(self, inp: PoolingInput) -> torch.Tensor:
        b, k = inp.nbr_mask.shape
        if k == 0:
            return inp.nbr_h.new_zeros(b, self.out_dim)
        # run the MLP on the valid neighbours only, then scatter into a -inf padded (B, K, D) tensor
        flat_idx = inp.nbr_mask.reshape(-1).nonzero().squeeze(1)  # (N,)
        h = inp.nbr_h.reshape(b * k, -1).index_select(0, flat_idx)
        pos = inp.nbr_pos.reshape(b * k, -1).index_select(0, flat_idx)
        z = F.leaky_relu(self.mlp(torch.cat((self.pos_embed(pos), h), dim=-1)), 0.1)  # (N, D)
        full = z.new_full((b * k, self.out_dim), float("-inf")).index_copy(0, flat_idx, z)
        pooled = full.view(b, k, self.out_dim).amax(dim=1)  # (B, D)
        has_any = inp.nbr_mask.any(dim=1, keepdim=True)
        return torch.where(has_any, pooled, torch.zeros_like(pooled))
