"""The pooling interface: neighbour encodings in, one pooling vector per sample out.

The backbone runs its shared LSTM encoder ONCE over the ego and the valid neighbours, scatters the
neighbour hidden states back into a padded (B, K, H) tensor and hands a ``PoolingInput`` to the
pooling. A pooling module has an ``out_dim`` attribute and
``forward(inp: PoolingInput) -> (B, out_dim)``; ``uses_neighbours = False`` lets the backbone skip
encoding neighbours altogether (V-LSTM). No pooling loops over samples or neighbours.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from trajpool.registry import Registry

POOLINGS: Registry[type["Pooling"]] = Registry("pooling")


@dataclass(frozen=True)
class PoolingInput:
    nbr_h: torch.Tensor  # (B, K, H) encoder hidden state of each neighbour; zeros where padded
    nbr_mask: torch.Tensor  # (B, K) bool, True for a real neighbour
    nbr_cell: torch.Tensor  # (B, K) int64 grid cell col*13 + row, -1 outside the grid / padding
    nbr_pos: torch.Tensor  # (B, K, F) each neighbour's normalised input features at t (relative position
    #                        in the model's representation: (Δx, Δy) / (r, φ) / (r, φ, Vr))


class Pooling(nn.Module):
    """Base class: subclasses set ``out_dim`` in ``__init__(hidden_dim, pos_dim, **options)``."""

    out_dim: int = 0
    uses_neighbours: bool = True

    def forward(self, inp: PoolingInput) -> torch.Tensor:  # pragma: no cover - interface
        raise NotImplementedError


def pooling_options(name: str) -> dict[str, Any]:
    """The options of the registered pooling ``name`` (its ``__init__`` arguments after ``hidden_dim`` and
    ``pos_dim``, each a ``ModelConfig`` field) with their defaults: the one place they are written."""
    params = list(inspect.signature(POOLINGS.get(name).__init__).parameters.values())[3:]  # self, hidden, pos
    return {p.name: p.default for p in params}
