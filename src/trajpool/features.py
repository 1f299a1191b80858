"""Feature settings (``FeatureConfig``), representations (SPEC §4) and the conversions between them.

``FeatureConfig`` is the one definition of what a batch holds: the representation and neighbourhood
(the model's: ``feature_config_for``) and the feature options a run trains with (``TrainConfig.features``,
recorded in every checkpoint as ``feature_config``). ``FEATURE_KEYS`` are its field names,
``OPTION_KEYS`` those that are options rather than the model's.

The batch assembly (``data/batch.py``) computes features from Cartesian relative positions, speeds and
headings; the models and metrics use ``to_cartesian`` and ``log_jacobian_xy`` to bring predictions in
(r, φ) back to Cartesian metres, so metrics of every model are comparable.
"""

from __future__ import annotations

import math
import typing
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal, Mapping

import numpy as np
import torch

from trajpool.constants import D_LAT, D_LON

Representation = Literal["cartesian", "polar", "polar_vr"]
AngleEncoding = Literal["raw", "sincos"]
Frame = Literal["fixed", "moving"]
REPRESENTATIONS: tuple[str, ...] = typing.get_args(Representation)
ANGLE_ENCODINGS: tuple[str, ...] = typing.get_args(AngleEncoding)
FRAMES: tuple[str, ...] = typing.get_args(Frame)


@dataclass(frozen=True)
class FeatureConfig:
    """What the batch contains. Distances in metres.

    ``neighbourhood``: "grid" (the 13×3 grid neighbours) or "distance" (|Δx| ≤ d_lat, |Δy| ≤ d_lon;
    d_lat/d_lon may only narrow what the dataset was prepared with). ``vr``: "paper"
    (Vr = (speed_i − ego speed at t)·cos(θ_i − φ_i)) or "range_rate" ((v⃗_i − v⃗_0(t))·r̂).
    ``angle_encoding="sincos"`` replaces φ by (sin φ, cos φ) in the inputs (never in ``fut``).
    ``frame`` (Cartesian inputs only; beyond the paper): "fixed" gives history positions relative to
    the ego at t (the paper); "moving" gives them in a frame that moves along the road (+y) with the
    ego's longitudinal speed at t, y_j − v_y(t)·(t_j − t), for ego and neighbours alike, so that
    constant-speed driving looks the same at every speed and a neighbour's history shows its motion
    relative to the ego (lateral positions, the targets ``fut`` and ``hist_xy`` are unchanged).
    ``lane_context`` (beyond the paper; the model's ``lane_context`` decides it): the batch also holds
    ``ego_context``, the ego's offset from its lane centre and the lanes to its left and right at t and
    ahead (``data/lanes.py``: estimated from the tracks' lane ids).

    A value outside a field's ``Literal`` choices is refused here, so a new option is one field.
    """

    representation: Representation = "cartesian"
    neighbourhood: Literal["grid", "distance"] = "grid"
    angle_encoding: AngleEncoding = "raw"
    vr: Literal["paper", "range_rate"] = "paper"
    d_lat: float = D_LAT
    d_lon: float = D_LON
    frame: Frame = "fixed"
    lane_context: bool = False

    def __post_init__(self) -> None:
        for name, valid in _CHOICES.items():
            if getattr(self, name) not in valid:
                raise ValueError(f"FeatureConfig.{name}={getattr(self, name)!r}; valid: {', '.join(valid)}")
        if self.frame == "moving" and self.representation != "cartesian":
            raise ValueError(f"FeatureConfig.frame='moving' is for Cartesian inputs; {self.representation} "
                             "features are relative already (r, φ about the ego at t; Vr)")

    @property
    def input_dim(self) -> int:
        return input_dim(self.representation, self.angle_encoding)

    @classmethod
    def from_mapping(cls, settings: Mapping[str, Any] | None) -> "FeatureConfig":
        """From saved settings (a checkpoint's ``feature_config``): unknown keys and None values ignored."""
        return cls(**_known(settings))


_CHOICES = {name: typing.get_args(hint) for name, hint in typing.get_type_hints(FeatureConfig).items()
            if typing.get_origin(hint) is Literal}  # the valid values of each Literal field
FEATURE_KEYS: tuple[str, ...] = tuple(f.name for f in fields(FeatureConfig))
MODEL_KEYS = ("representation", "neighbourhood", "lane_context")  # what a model's weights decide
OPTION_KEYS: tuple[str, ...] = tuple(k for k in FEATURE_KEYS if k not in MODEL_KEYS)  # a run's feature options


def _known(settings: Mapping[str, Any] | FeatureConfig | None) -> dict[str, Any]:
    if isinstance(settings, FeatureConfig):
        return asdict(settings)
    return {k: v for k, v in (settings or {}).items() if k in FEATURE_KEYS and v is not None}


def feature_config_for(model: Any, stored: Mapping[str, Any] | FeatureConfig | None = None) -> FeatureConfig:
    """The ``FeatureConfig`` a model is fed with: the stored settings (a run's, when present) over the
    options of the model's own config (its ``angle_encoding``) over the defaults; the representation,
    neighbourhood and lane context always the model's."""
    # not only trajpool models: evaluate_model feeds any module with a representation and neighbourhood
    # (the tests' stand-ins have no config)
    own = getattr(model, "config", {}) or {}
    kwargs = {k: own[k] for k in OPTION_KEYS if k in own}
    kwargs.update(_known(stored))
    kwargs.update(model_features(model))
    return FeatureConfig(**kwargs)


def model_features(model: Any) -> dict[str, Any]:
    """The ``MODEL_KEYS`` settings a model's weights decide (models without lane context: False)."""
    return {"representation": model.representation, "neighbourhood": model.neighbourhood,
            "lane_context": bool(getattr(model, "lane_context", False))}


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


def polar_np(xy: np.ndarray, heading: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """numpy ``cart_to_polar``: (…, 2) (Δx, Δy) → (…, 2) (r, φ = atan2(Δy, Δx)); φ = heading at r < eps."""
    x, y = xy[..., 0], xy[..., 1]
    r = np.sqrt(x * x + y * y)
    phi = np.where(r < eps, heading, np.arctan2(y, x))
    return np.stack((r, phi), axis=-1).astype(np.float32, copy=False)
