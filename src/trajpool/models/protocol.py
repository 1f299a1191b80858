"""The model interface: what checkpoints, training, prediction, export and the commands rely on.

Every registered model (``MODELS``, ``create_model``) is an ``nn.Module`` with the attributes of
``TrajectoryPredictor``; the type checker holds each registry entry to it (they are typed to return
one), so code that has a ``TrajectoryPredictor`` reads ``model.name`` or ``model.trainable`` directly.
The evaluation functions (``evaluate.evaluate``) and ``predict.Predictor`` take less, a
``PredictingModule``: an ``nn.Module`` whose call returns a ``Prediction`` and that says which features
it takes (the tests' stand-ins have no ``name`` or ``config``).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any, Protocol, Self

import torch

from trajpool.data.batch_types import Batch
from trajpool.models.config import ModelConfig
from trajpool.models.prediction import Prediction


class PredictingModule(Protocol):
    """An ``nn.Module`` whose ``module(batch, modes)`` is a ``Prediction``, fed with batches of
    ``representation`` and ``neighbourhood``; of ``nn.Module`` only the part used through these types."""

    representation: str  # "cartesian" | "polar" | "polar_vr": the features it takes, the space it predicts in
    neighbourhood: str  # "grid" | "distance": which neighbours its batches hold
    training: bool

    def __call__(self, batch: Batch, modes: str = "true") -> Prediction: ...

    def eval(self) -> Self: ...

    def train(self, mode: bool = True) -> Self: ...

    def to(self, device: torch.device | str) -> Self: ...

    def parameters(self, recurse: bool = True) -> Iterator[torch.nn.Parameter]: ...

    def buffers(self, recurse: bool = True) -> Iterator[torch.Tensor]: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state_dict: Mapping[str, Any], strict: bool = True) -> Any: ...


class TrajectoryPredictor(PredictingModule, Protocol):
    """A registered model: ``model(batch, modes)`` → ``Prediction``, and what it was built as."""

    name: str  # the registry name: create_model(model.name, model.config) rebuilds it
    config: ModelConfig  # the resolved architecture
    maneuvers: bool  # maneuver recognition: lat/lon logits, 9 modes with modes="all"
    trainable: bool  # False for the kinematic baselines (nothing to train)
    input_dim: int  # channels per history point
    output_dim: int  # channels of the predicted distribution per future step
    in_mean: torch.Tensor  # (input_dim,) input normalisation (buffers, saved with the weights)
    in_std: torch.Tensor

    def set_normalization(self, mean: torch.Tensor, std: torch.Tensor) -> None: ...


def as_module(model: PredictingModule) -> torch.nn.Module:
    """``model`` as the ``nn.Module`` it is, for what takes a module by type (DistributedDataParallel)."""
    if not isinstance(model, torch.nn.Module):
        raise TypeError(f"{type(model).__name__} is not a torch.nn.Module")
    return model
