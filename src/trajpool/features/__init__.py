"""Features: what a batch holds (``FeatureConfig``), the representations (``representations``) and the
frames of the Cartesian inputs (``frames``), docs/reference.md §4.

``FeatureConfig`` is the one definition of what a batch holds: the representation and neighbourhood
(the model's: ``feature_config_for``) and the feature options a run trains with (``TrainConfig.features``,
recorded in every checkpoint as ``feature_config``). ``FEATURE_KEYS`` are its field names,
``OPTION_KEYS`` those that are options rather than the model's.
"""

from __future__ import annotations

import typing
from dataclasses import asdict, dataclass, fields
from typing import Any, ClassVar, Literal, Mapping

from trajpool.constants import D_LAT, D_LON
from trajpool.features.frames import FRAMES, Frame
from trajpool.features.representations import REPRESENTATION_NAMES, Representation, representation
from trajpool.removed import FEATURE_REMOVED, check_removed

RepresentationName = Literal["cartesian", "polar", "polar_vr"]
REPRESENTATIONS: tuple[str, ...] = REPRESENTATION_NAMES


@dataclass(frozen=True)
class FeatureConfig:
    """What the batch contains. Distances in metres.

    ``neighbourhood``: "grid" (the 13×3 grid neighbours) or "distance" (|Δx| ≤ d_lat, |Δy| ≤ d_lon;
    d_lat/d_lon may only narrow what the dataset was prepared with). ``frame`` (Cartesian inputs only;
    ``frames``): "fixed" about the ego at t (the paper) or "moving" with its longitudinal speed.
    ``lane_context`` (the model's ``lane_context`` decides it): the batch also holds ``ego_context``,
    the ego's offset from its lane centre and the lanes to its left and right at t and ahead
    (``data/lanes.py``).

    A value outside a field's ``Literal`` choices is refused here, so a new option is one field.
    """

    representation: RepresentationName = "cartesian"
    neighbourhood: Literal["grid", "distance"] = "grid"
    d_lat: float = D_LAT
    d_lon: float = D_LON
    frame: Frame = "fixed"
    lane_context: bool = False

    REMOVED: ClassVar[Mapping[str, Any]] = FEATURE_REMOVED  # measured and removed (docs/ablations.md)

    def __post_init__(self) -> None:
        for name, valid in _CHOICES.items():
            if getattr(self, name) not in valid:
                raise ValueError(f"FeatureConfig.{name}={getattr(self, name)!r}; valid: {', '.join(valid)}")
        if self.frame == "moving" and self.representation != "cartesian":
            raise ValueError(f"FeatureConfig.frame='moving' is for Cartesian inputs; {self.representation} "
                             "features are relative already (r, φ about the ego at t; Vr)")

    @property
    def input_dim(self) -> int:
        return representation(self.representation).input_dim

    @classmethod
    def from_mapping(cls, settings: Mapping[str, Any] | None) -> "FeatureConfig":
        """From saved settings (a checkpoint's ``feature_config``): unknown keys and None values ignored;
        a removed option at a value other than its neutral one is refused (``trajpool.removed``)."""
        check_removed(FEATURE_REMOVED, dict(settings or {}), "features.")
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
    defaults; the representation, neighbourhood and lane context always the model's. (Not only
    trajpool models: evaluate_model feeds any module with a representation and neighbourhood.)"""
    if stored is not None and not isinstance(stored, FeatureConfig):
        check_removed(FEATURE_REMOVED, dict(stored), "features.")
    return FeatureConfig(**{**_known(stored), **model_features(model)})


def model_features(model: Any) -> dict[str, Any]:
    """The ``MODEL_KEYS`` settings a model's weights decide (models without lane context: False)."""
    return {"representation": model.representation, "neighbourhood": model.neighbourhood,
            "lane_context": bool(getattr(model, "lane_context", False))}


__all__ = ["FRAMES", "FeatureConfig", "FEATURE_KEYS", "MODEL_KEYS", "OPTION_KEYS", "REPRESENTATIONS", "Representation",
           "feature_config_for", "model_features", "representation"]
