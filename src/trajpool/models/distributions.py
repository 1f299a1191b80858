"""Gaussian output distributions: raw network outputs → (mean, scale_tril), log-densities, sampling.

Every covariance is carried as its lower-triangular Cholesky factor L (Σ = L Lᵀ) with a strictly
positive diagonal, so Σ is positive-definite by construction (docs/reference.md §5; §8: the references'
shared, clipped ρ could make the 3-D Σ indefinite). Log-densities use a triangular solve (forward
substitution over the D ≤ 3 dimensions, not over samples) and log|Σ| = 2 Σ log diag(L): nothing divides
by a σ that can reach 0, because raw log-σ values are clamped to ``LOG_SIGMA_RANGE`` before ``exp``.

Shapes: ``raw`` is (…, P) with P = 5 (bivariate) or 9 (trivariate); ``mean`` (…, D); ``scale_tril``
(…, D, D). Units are those of the model's output space (metres, radians, m/s), see ``features``.
"""

from __future__ import annotations

import math

import torch

LOG_SIGMA_RANGE = (-9.0, 9.0)  # clamp of raw log σ (scaled units): σ ∈ scale · [1.2e-4, 8.1e3]
OFFDIAG_MAX = 10.0  # clamp of the unit-triangular off-diagonals of the 3-D factor (|corr| ≤ 0.995)
MEAN_MAX = 1e4  # clamp of raw means (scaled units): far beyond any highway, keeps (x - μ)² finite
RHO_MAX = 0.999  # |ρ| bound of the bivariate correlation: keeps 1 - ρ² ≥ 2e-3
LOG_2PI = math.log(2.0 * math.pi)

NUM_PARAMS = {2: 5, 3: 9}  # raw outputs per step for a D-dimensional Gaussian


def bivariate_from_raw(raw: torch.Tensor, scale: torch.Tensor | None = None,
                       offset: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """(…, 5) raw (μ1, μ2, log σ1, log σ2, atanh-ish ρ) → mean (…, 2), scale_tril (…, 2, 2).

    σ = exp(clamped raw) · scale and μ = raw · scale + offset, with ``scale`` / ``offset`` (2,) fixed
    per-channel constants (default 1 / 0) so the output layer works on O(1) numbers. ρ = tanh,
    bounded by ``RHO_MAX``. L = [[σ1, 0], [ρ σ2, σ2 √(1 - ρ²)]].
    """
    mean = raw[..., 0:2].clamp(-MEAN_MAX, MEAN_MAX)
    log_sigma = raw[..., 2:4].clamp(*LOG_SIGMA_RANGE)
    if scale is not None:
        mean = mean * scale
        log_sigma = log_sigma + torch.log(scale)
    if offset is not None:
        mean = mean + offset
    sigma = torch.exp(log_sigma)
    rho = torch.tanh(raw[..., 4]) * RHO_MAX
    s1, s2 = sigma[..., 0], sigma[..., 1]
    zero = torch.zeros_like(s1)
    row0 = torch.stack((s1, zero), dim=-1)
    row1 = torch.stack((rho * s2, s2 * torch.sqrt(1.0 - rho * rho)), dim=-1)
    return mean, torch.stack((row0, row1), dim=-2)


def trivariate_from_raw(raw: torch.Tensor, scale: torch.Tensor | None = None,
                        offset: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """(…, 9) raw (μ1..3, log σ1..3, u21, u31, u32) → mean (…, 3), scale_tril (…, 3, 3).

    L = diag(σ) · U with U unit lower-triangular (off-diagonals clamped to ±``OFFDIAG_MAX``) and
    σ = exp(clamped raw) > 0, so diag(L) = σ and Σ = L Lᵀ is positive-definite; bounded U keeps the
    triangular solve in ``log_prob`` finite. A per-channel ``scale`` s multiplies row i by s_i
    (still lower triangular with a positive diagonal), so every channel keeps its physical units.
    """
    mean = raw[..., 0:3].clamp(-MEAN_MAX, MEAN_MAX)
    diag = torch.exp(raw[..., 3:6].clamp(*LOG_SIGMA_RANGE))
    zero = torch.zeros_like(raw[..., 0])
    off = raw[..., 6:9].clamp(-OFFDIAG_MAX, OFFDIAG_MAX)
    l21, l31, l32 = diag[..., 1] * off[..., 0], diag[..., 2] * off[..., 1], diag[..., 2] * off[..., 2]
    rows = (torch.stack((diag[..., 0], zero, zero), -1),
            torch.stack((l21, diag[..., 1], zero), -1),
            torch.stack((l31, l32, diag[..., 2]), -1))
    tril = torch.stack(rows, dim=-2)
    if scale is not None:
        mean = mean * scale
        tril = tril * scale.unsqueeze(-1)
    if offset is not None:
        mean = mean + offset
    return mean, tril


def from_raw(raw: torch.Tensor, dim: int, scale: torch.Tensor | None = None,
             offset: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Dispatch on the output dimension D (2 or 3)."""
    if dim == 2:
        return bivariate_from_raw(raw, scale, offset)
    if dim == 3:
        return trivariate_from_raw(raw, scale, offset)
    raise ValueError(f"unsupported output dimension {dim}; expected 2 or 3")


def log_prob(x: torch.Tensor, mean: torch.Tensor, scale_tril: torch.Tensor) -> torch.Tensor:
    """log N(x | mean, L Lᵀ) for (…, D) points, broadcasting over leading dims → (…).

    Forward substitution z = L⁻¹ (x - μ) written out over the D dimensions (D ≤ 3; each division is by
    a diagonal entry, which is exp of a clamped value and so bounded away from 0).
    """
    diff = x - mean
    dim = diff.shape[-1]
    z: list[torch.Tensor] = []
    for i in range(dim):
        acc = diff[..., i]
        for j in range(i):
            acc = acc - scale_tril[..., i, j] * z[j]
        z.append(acc / scale_tril[..., i, i])
    maha, log_det = z[0] * z[0], torch.log(scale_tril[..., 0, 0])
    for i in range(1, dim):
        maha = maha + z[i] * z[i]
        log_det = log_det + torch.log(scale_tril[..., i, i])
    return -0.5 * maha - log_det - 0.5 * dim * LOG_2PI


def marginal(mean: torch.Tensor, scale_tril: torch.Tensor, dims: int = 2) -> tuple[torch.Tensor, torch.Tensor]:
    """The marginal of the first ``dims`` channels: exact for a Gaussian, because the top-left block of
    a lower-triangular L is the Cholesky factor of the top-left block of Σ."""
    return mean[..., :dims], scale_tril[..., :dims, :dims]


def sample(mean: torch.Tensor, scale_tril: torch.Tensor, num: int = 1,
           generator: torch.Generator | None = None) -> torch.Tensor:
    """(num, …, D) draws μ + L ε, ε ~ N(0, I)."""
    eps = torch.randn((num, *mean.shape), dtype=mean.dtype, device=mean.device, generator=generator)
    return mean + (scale_tril @ eps.unsqueeze(-1)).squeeze(-1)


def mixture_log_prob(component_log_prob: torch.Tensor, log_weights: torch.Tensor) -> torch.Tensor:
    """log Σ_m w_m p_m with log-sum-exp. ``component_log_prob`` (B, M, …), ``log_weights`` (B, M)."""
    extra = component_log_prob.dim() - log_weights.dim()
    lw = log_weights.reshape(*log_weights.shape, *([1] * extra))
    return torch.logsumexp(component_log_prob + lw, dim=1)


class Gaussian:
    """A (batched) multivariate Gaussian as mean + Cholesky factor: mean, covariance, log_prob, sample."""

    def __init__(self, mean: torch.Tensor, scale_tril: torch.Tensor) -> None:
        self.mean = mean
        self.scale_tril = scale_tril

    @classmethod
    def from_raw(cls, raw: torch.Tensor, dim: int, scale: torch.Tensor | None = None,
                 offset: torch.Tensor | None = None) -> "Gaussian":
        return cls(*from_raw(raw, dim, scale, offset))

    @property
    def covariance(self) -> torch.Tensor:
        return self.scale_tril @ self.scale_tril.transpose(-1, -2)

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        return log_prob(x, self.mean, self.scale_tril)

    def sample(self, num: int = 1, generator: torch.Generator | None = None) -> torch.Tensor:
        return sample(self.mean, self.scale_tril, num, generator)

    def marginal(self, dims: int = 2) -> "Gaussian":
        return Gaussian(*marginal(self.mean, self.scale_tril, dims))
