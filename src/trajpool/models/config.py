"""``ModelConfig``: the architecture of a registered model as plain typed data (docs/reference.md §5).

It is ``TrainConfig.model_args`` (``model_args.enc_dim=128`` on the command line, ``[model_args]`` in a
TOML file), every model's ``config`` and what a checkpoint stores. ``None`` means "the model's default"
(``models/zoo.py``: the grid neighbourhood for S-LSTM and CSP, maneuver recognition for Polar-Vr) or
"the pooling's default" for the pooling sizes (their ``__init__`` signatures); ``create_model`` fills
them, so a built model's ``config`` holds every value it was built with and rebuilds it exactly.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, fields
from typing import Any, ClassVar, Literal, Mapping

from trajpool.config import from_dict
from trajpool.removed import MODEL_REMOVED

Neighbourhood = Literal["grid", "distance"]
Anchor = Literal["none", "speed"]
OutputSpace = Literal["native", "cartesian"]
POOLING_FIELDS = ("cell_fc", "conv_dim", "out_channels", "pos_embed_dim", "mlp_dim")  # read by one pooling each


@dataclass(frozen=True)
class ModelConfig:
    """Sizes and switches of the encoder–decoder (docs/reference.md §5)."""

    neighbourhood: Neighbourhood | None = None  # which neighbours the model pools; None = the model's
    maneuvers: bool | None = None  # maneuver recognition (9 modes); None = the model's
    embed_dim: int = 32  # input embedding
    enc_dim: int = 64  # encoder LSTM, shared by ego and neighbours
    dyn_dim: int = 32  # ego dynamics
    dec_dim: int = 128  # decoder LSTM
    # what the decoder's output is added to: "none" a fixed offset (the paper), "speed" the
    # extrapolation of the recorded speed at t along the heading at t (trajpool's recipe)
    anchor: Anchor = "none"
    lane_context: bool = False  # the ego's lane context at t (data/lanes.py) into the encoding
    context_dim: int = 16  # its embedding
    # the space of the predicted mixture: "native" the inputs' (the paper), "cartesian" metres about O
    # (changes only the polar models; trajpool's recipe for Polar)
    output_space: OutputSpace = "native"
    cell_fc: bool | None = None  # S-LSTM: a fully connected layer per grid cell (the paper; the reference omits it)
    conv_dim: int | None = None  # CSP: channels of the first convolution
    out_channels: int | None = None  # CSP: channels of the second
    pos_embed_dim: int | None = None  # S-GAN, Polar, Polar-Vr: embedding of a neighbour's position at t
    mlp_dim: int | None = None  # S-GAN, Polar, Polar-Vr: the pooling MLP

    REMOVED: ClassVar[Mapping[str, Any]] = MODEL_REMOVED  # measured and removed (docs/ablations.md)

    def __post_init__(self) -> None:
        for name, valid in _CHOICES.items():
            value = getattr(self, name)
            if value is not None and value not in valid:
                raise ValueError(f"model_args.{name}={value!r}; valid: {', '.join(map(str, valid))}")
        for name in ("embed_dim", "enc_dim", "dyn_dim", "dec_dim", "context_dim", "conv_dim", "out_channels",
                     "pos_embed_dim", "mlp_dim"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                raise ValueError(f"model_args.{name} must be a positive integer, got {value!r}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> "ModelConfig":
        """From a stored or given dict (checkpoints, config.json, keyword arguments): values coerced to
        the field types, unknown keys refused, removed options handled (``trajpool.removed``)."""
        return from_dict(cls, dict(data or {}), prefix="model_args.")


def _choices(hint: Any) -> tuple[Any, ...] | None:
    args = typing.get_args(hint)
    for arg in args or (hint,):
        if typing.get_origin(arg) is Literal:
            return typing.get_args(arg)
    return None


_CHOICES = {name: c for name, hint in typing.get_type_hints(ModelConfig).items()
            if name in {f.name for f in fields(ModelConfig)} and (c := _choices(hint)) is not None}
MODEL_ARG_KEYS: tuple[str, ...] = tuple(f.name for f in fields(ModelConfig))
