"""What every model returns: a mixture of Gaussians per future step, in its own output space.

Metrics and reports never look inside a model: they take a ``Prediction`` and the batch. Means and
covariances are in the model's output space (see ``features.representations``); ``mean_xy`` / ``cov_xy`` give the
Cartesian-metre view (exact for Cartesian models; for polar ones the mean is mapped exactly and the
covariance through the Jacobian of the (r, φ) → (x, y) map, a first-order approximation used only for
plots and exported modes, never for the NLL).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from trajpool.features.representations import representation


@dataclass(frozen=True)
class Prediction:
    representation: str  # "cartesian" | "polar" | "polar_vr"
    mean: torch.Tensor  # (B, M, 25, D) per mode, model output space
    scale_tril: torch.Tensor  # (B, M, 25, D, D) lower-triangular Cholesky factor of each covariance
    log_weights: torch.Tensor  # (B, M) log P(mode | X); M = 9 (mode = lat*3 + lon) or 1
    lat_logits: torch.Tensor | None = None  # (B, 3) when the model has maneuver recognition
    lon_logits: torch.Tensor | None = None  # (B, 3)

    @property
    def num_modes(self) -> int:
        return int(self.mean.shape[1])

    @property
    def covariance(self) -> torch.Tensor:
        """(B, M, 25, D, D) Σ = L Lᵀ."""
        return self.scale_tril @ self.scale_tril.transpose(-1, -2)

    @property
    def best_mode(self) -> torch.Tensor:
        """(B,) index of the most probable mode (the point prediction for RMSE, docs/reference.md §5)."""
        return self.log_weights.argmax(dim=1)

    @property
    def mean_xy(self) -> torch.Tensor:
        """(B, M, 25, 2) Cartesian metres relative to O."""
        return representation(self.representation).to_xy(self.mean)

    @property
    def point_xy(self) -> torch.Tensor:
        """(B, 25, 2) mean of the most probable mode, Cartesian metres."""
        return self.mode_xy(self.best_mode)

    @property
    def mixture_xy(self) -> torch.Tensor:
        """(B, 25, 2) the mixture's mean in Cartesian metres, Σ_m P(m) μ_m: the squared-error-optimal point
        of the model's own distribution (a named point convention beside the most probable mode's mean)."""
        w = torch.softmax(self.log_weights, dim=1)
        return (w[:, :, None, None] * self.mean_xy).sum(1)

    def mode_xy(self, mode: torch.Tensor) -> torch.Tensor:
        """(B, 25, 2) the mean of mode ``mode`` (B,) of each sample, Cartesian metres."""
        idx = mode.long().view(-1, 1, 1, 1).expand(-1, 1, self.mean.shape[2], 2)
        return self.mean_xy.gather(1, idx).squeeze(1)

    @property
    def cov_xy(self) -> torch.Tensor:
        """(B, M, 25, 2, 2) position covariance in Cartesian metres (first order for polar outputs)."""
        cov = self.covariance[..., :2, :2]
        if self.representation == "cartesian":
            return cov
        r, phi = self.mean[..., 0], self.mean[..., 1]
        c, s = torch.cos(phi), torch.sin(phi)
        jac = torch.stack((torch.stack((c, -r * s), -1), torch.stack((s, r * c), -1)), -2)  # (…, 2, 2)
        return jac @ cov @ jac.transpose(-1, -2)
