"""Feature representations (SPEC §4) and the conversions between them.

The batch assembly (``data/batch.py``) computes features from Cartesian relative positions, speeds and
headings; the models and metrics use ``to_cartesian`` and ``log_jacobian_xy`` to bring predictions in
(r, φ) back to Cartesian metres, so metrics of every model are comparable.
"""

from __future__ import annotations

import math

import torch

REPRESENTATIONS = ("cartesian", "polar", "polar_vr")
ANGLE_ENCODINGS = ("raw", "sincos")


def input_dim(representation: str, angle_encoding: str = "raw") -> int:
    """Channels per history point."""
    if representation not in REPRESENTATIONS:
        raise KeyError(f"unknown representation {representation!r}; valid: {', '.join(REPRESENTATIONS)}")
    base = {"cartesian": 2, "polar": 2, "polar_vr": 3}[representation]
    return base + (1 if representation != "cartesian" and angle_encoding == "sincos" else 0)


def output_dim(representation: str) -> int:
    """Channels of the predicted distribution per future step (positions are never sin/cos-encoded)."""
    return {"cartesian": 2, "polar": 2, "polar_vr": 3}[representation]


def cart_to_polar(xy: torch.Tensor, heading: torch.Tensor | None = None, eps: float = 1e-6) -> torch.Tensor:
    """(…, 2) (Δx, Δy) → (…, 2) (r, φ), φ = atan2(Δy, Δx) in (-π, π].

    At r < eps φ is undefined; it is set to ``heading`` (broadcastable to xy[..., 0]) when given
    (SPEC §4: the ego at t has φ = its heading), else to π/2 (straight ahead along +y).
    """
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


def to_cartesian(points: torch.Tensor, representation: str) -> torch.Tensor:
    """Predicted or target points in model output space → Cartesian metres (…, 2)."""
    if representation == "cartesian":
        return points[..., :2]
    return polar_to_cart(points)


def log_jacobian_xy(points: torch.Tensor, representation: str, eps: float = 1e-3) -> torch.Tensor:
    """log |∂(r, φ)/∂(x, y)| at the given points (model space), so that log p_xy = log p_rφ + this.

    For polar outputs p_xy = p_rφ / r, i.e. log p_xy = log p_rφ − log r; zero for Cartesian.
    ``eps`` (metres) keeps the density finite for a point at the origin.
    """
    if representation == "cartesian":
        return torch.zeros(points.shape[:-1], dtype=points.dtype, device=points.device)
    return -torch.log(points[..., 0].clamp_min(eps))


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Angles to (-π, π]."""
    return torch.remainder(a + math.pi, 2 * math.pi) - math.pi
