"""The batch every model receives: padded tensors, each with its mask (the interface between
``data/batch.py`` (assembly), ``features.py`` (representations) and ``models/``).

Positions are relative to O = the ego's position at the prediction time t (translation invariance),
in the batch's representation (``features.REPRESENTATIONS``):
  cartesian: (Δx, Δy) m · polar: (r m, φ rad) · polar_vr: (r m, φ rad, Vr m/s)
(with ``angle_encoding="sincos"`` φ becomes (sin φ, cos φ), one more channel).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch


@dataclass(frozen=True)
class Batch:
    representation: str  # "cartesian" | "polar" | "polar_vr"
    hist: torch.Tensor  # (B, 16, F) ego history t-30 … t (every 2nd frame), representation features
    nbr_hist: torch.Tensor  # (B, K, 16, F) neighbour histories (zeros where padded)
    nbr_mask: torch.Tensor  # (B, K) bool, True for a real neighbour
    nbr_cell: torch.Tensor  # (B, K) int64 grid cell col*13 + row in [0, 39); -1 outside the grid / padding
    fut: torch.Tensor  # (B, 25, D) ego future t+2 … t+50 in model output space (D = 2, or 3 for polar_vr)
    fut_mask: torch.Tensor  # (B, 25) bool, False where the future step does not exist
    hist_xy: torch.Tensor  # (B, 16, 2) ego history, Cartesian metres relative to O (always present)
    fut_xy: torch.Tensor  # (B, 25, 2) ego future, Cartesian metres relative to O (the metric target)
    nbr_xy: torch.Tensor  # (B, K, 16, 2) neighbour histories, Cartesian metres relative to O
    ego_speed: torch.Tensor  # (B,) m/s at t
    ego_heading: torch.Tensor  # (B,) rad at t, same axes as φ (π/2 = straight along +y)
    lat: torch.Tensor  # (B,) int64 lateral maneuver: 0 keep, 1 left, 2 right
    lon: torch.Tensor  # (B,) int64 longitudinal maneuver: 0 constant, 1 slowing, 2 speeding
    cls: torch.Tensor  # (B,) int64 evaluation class: 0 keep, 1 merge, 2 left, 3 right
    index: torch.Tensor  # (B,) int64 sample indices in the dataset
    # (B, 9) the ego's lane context at t (offset from its lane centre m, + right; lanes to its left and
    # right, here and ahead: data/lanes.py COLUMNS): only with ``FeatureConfig.lane_context``, else None
    ego_context: torch.Tensor | None = None

    def __len__(self) -> int:
        return int(self.hist.shape[0])

    def to(self, device: torch.device | str, non_blocking: bool = False) -> "Batch":
        """A new batch on ``device`` (never mutates this one)."""
        moved = {f.name: getattr(self, f.name).to(device, non_blocking=non_blocking)
                 for f in fields(self) if isinstance(getattr(self, f.name), torch.Tensor)}
        return replace(self, **moved)

    def pin_memory(self) -> "Batch":
        moved = {f.name: getattr(self, f.name).pin_memory()
                 for f in fields(self) if isinstance(getattr(self, f.name), torch.Tensor)}
        return replace(self, **moved)
