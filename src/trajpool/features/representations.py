"""One object per representation (docs/reference.md §4): how positions about O are encoded for a
model, and how its predictions come back to Cartesian metres.

Every history point, neighbour and target is first a Cartesian offset (Δx, Δy) from O, the ego at t.
A representation then

- ``encode``s it (numpy, in the batch assembly: torch ops there would start a second OpenMP team
  beside the training step's) into the model's input channels: (Δx, Δy) m, (r m, φ rad) or
  (r, φ, Vr m/s);
- ``from_xy`` gives the position channels of a Cartesian point in torch (targets, the speed anchor of
  a polar output), ``to_xy`` brings a prediction back to metres, ``log_jacobian_xy`` converts its
  density (p_xy = p_rφ / r), and ``align`` puts a target angle on the branch nearest the prediction;
- carries the fixed conditioning of the decoder's output (``output_scale``, ``output_offset``: means
  are raw · scale + offset and σ's exp(raw) · scale, so the last layer works with O(1) numbers
  although positions reach ~150 m at 5 s; the offset π/2 on φ is "straight ahead").

φ = atan2(Δy, Δx) in (−π, π]; at r ≈ 0 (the ego at t) it is the point's own heading. Polar-Vr's
Vr_i(j) = (V_i(j) − V_0(t)) · cos(θ_i(j) − φ_i(j)), the paper's radial velocity.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
import torch


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Angles to (−π, π]."""
    return torch.remainder(a + math.pi, 2 * math.pi) - math.pi


def polar_np(xy: np.ndarray, heading: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """(…, 2) (Δx, Δy) → (…, 2) float32 (r, φ = atan2(Δy, Δx)); φ = ``heading`` at r < eps.
    numpy, not torch: torch.atan2 on CPU is ~10× slower (tested equal to ``cart_to_polar``)."""
    x, y = xy[..., 0], xy[..., 1]
    r = np.sqrt(x * x + y * y)
    phi = np.where(r < eps, heading, np.arctan2(y, x))
    return np.stack((r, phi), axis=-1).astype(np.float32, copy=False)


def cart_to_polar(xy: torch.Tensor, heading: torch.Tensor | None = None, eps: float = 1e-6) -> torch.Tensor:
    """(…, 2) (Δx, Δy) → (…, 2) (r, φ); at r < eps φ = ``heading`` (broadcastable to xy[..., 0]) when
    given, else π/2 (straight ahead along +y)."""
    x, y = xy[..., 0], xy[..., 1]
    r = torch.sqrt(x * x + y * y)
    phi = torch.atan2(y, x)
    fallback = torch.full_like(phi, math.pi / 2) if heading is None else torch.broadcast_to(heading, phi.shape)
    phi = torch.where(r < eps, fallback.to(phi.dtype), phi)
    return torch.stack((r, phi), dim=-1)


def polar_to_cart(rphi: torch.Tensor) -> torch.Tensor:
    """(…, ≥2) (r, φ, …) → (…, 2) (Δx, Δy)."""
    r, phi = rphi[..., 0], rphi[..., 1]
    return torch.stack((r * torch.cos(phi), r * torch.sin(phi)), dim=-1)


class Representation:
    """Cartesian (Δx, Δy) in metres: the S-LSTM, CSP and S-GAN inputs, and every Cartesian output."""

    name: ClassVar[str] = "cartesian"
    input_dim: ClassVar[int] = 2  # channels per history point
    output_dim: ClassVar[int] = 2  # channels of the predicted distribution per future step
    output_scale: ClassVar[tuple[float, ...]] = (1.0, 10.0)
    output_offset: ClassVar[tuple[float, ...]] = (0.0, 0.0)

    def encode(self, xy: np.ndarray, speed: np.ndarray, heading: np.ndarray, v0: np.ndarray,
               h0: np.ndarray) -> np.ndarray:
        """(…, 2) offsets from O → (…, input_dim) float32 inputs. ``speed``/``heading`` (…) are the
        vehicle's at each point, ``v0``/``h0`` the ego's at t (broadcastable)."""
        return xy

    def from_xy(self, xy: torch.Tensor, heading: torch.Tensor | None = None) -> torch.Tensor:
        """(…, 2) Cartesian metres → the position channels of this representation."""
        return xy

    def to_xy(self, points: torch.Tensor) -> torch.Tensor:
        """(…, ≥2) points in this representation → (…, 2) Cartesian metres."""
        return points[..., :2]

    def log_jacobian_xy(self, points: torch.Tensor, eps: float = 1e-3) -> torch.Tensor:
        """log |∂(this)/∂(x, y)| at ``points``, so that log p_xy = log p_this + this (0 for Cartesian)."""
        return torch.zeros(points.shape[:-1], dtype=points.dtype, device=points.device)

    def align(self, target: torch.Tensor, mean: torch.Tensor) -> torch.Tensor:
        """``target`` (B, 1, 25, D) broadcast against ``mean`` (B, M, 25, D), angles on μ's branch."""
        return target


class Polar(Representation):
    """(r, φ) about O: the Polar inputs and output."""

    name = "polar"
    output_scale: ClassVar[tuple[float, ...]] = (10.0, 0.1)
    output_offset: ClassVar[tuple[float, ...]] = (0.0, math.pi / 2)

    def encode(self, xy: np.ndarray, speed: np.ndarray, heading: np.ndarray, v0: np.ndarray,
               h0: np.ndarray) -> np.ndarray:
        return polar_np(xy, heading)

    def from_xy(self, xy: torch.Tensor, heading: torch.Tensor | None = None) -> torch.Tensor:
        return cart_to_polar(xy, heading)

    def to_xy(self, points: torch.Tensor) -> torch.Tensor:
        return polar_to_cart(points)

    def log_jacobian_xy(self, points: torch.Tensor, eps: float = 1e-3) -> torch.Tensor:
        """p_xy = p_rφ / r: −log r (``eps`` m keeps the density finite at the origin)."""
        return -torch.log(points[..., 0].clamp_min(eps))

    def align(self, target: torch.Tensor, mean: torch.Tensor) -> torch.Tensor:
        phi = mean[..., 1] + wrap_angle(target[..., 1] - mean[..., 1])
        return torch.cat((target[..., :1].expand_as(phi.unsqueeze(-1)), phi.unsqueeze(-1),
                          target[..., 2:].expand(*phi.shape, target.shape[-1] - 2)), dim=-1)


class PolarVr(Polar):
    """(r, φ, Vr): Polar-Vr's inputs and trivariate output."""

    name = "polar_vr"
    input_dim = 3
    output_dim = 3
    output_scale = (10.0, 0.1, 1.0)
    output_offset = (0.0, math.pi / 2, 0.0)

    def encode(self, xy: np.ndarray, speed: np.ndarray, heading: np.ndarray, v0: np.ndarray,
               h0: np.ndarray) -> np.ndarray:
        rphi = polar_np(xy, heading)
        vr = (speed - v0) * np.cos(heading - rphi[..., 1])  # Vr = (V_i(j) − V_0(t)) · cos(θ_i(j) − φ_i(j))
        return np.concatenate((rphi, vr[..., None].astype(np.float32)), axis=-1)


REPRESENTATIONS: dict[str, Representation] = {r.name: r for r in (Representation(), Polar(), PolarVr())}
REPRESENTATION_NAMES: tuple[str, ...] = tuple(REPRESENTATIONS)


def representation(name: str) -> Representation:
    """The representation called ``name``; a KeyError lists the valid ones."""
    try:
        return REPRESENTATIONS[name]
    except KeyError:
        raise KeyError(f"unknown representation {name!r}; valid: {', '.join(REPRESENTATIONS)}") from None
