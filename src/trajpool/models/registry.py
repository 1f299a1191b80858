"""The model registry: a name → an entry function → one builder (timm style).

``create_model(name, **kwargs)`` ignores keyword arguments that are ``None``, so a command-line
default of ``None`` never overrides a model default. Every model's ``config`` is the full dict of
its resolved constructor arguments, so ``create_model(model.name, **model.config)`` rebuilds it.
"""

from __future__ import annotations

from typing import Any, Callable

from trajpool.models.protocol import TrajectoryPredictor
from trajpool.registry import Registry

MODELS: Registry[Callable[..., TrajectoryPredictor]] = Registry("model")


def create_model(name: str, **kwargs: Any) -> TrajectoryPredictor:
    """Build the registered model ``name``; ``None`` kwargs are dropped, unknown ones raise ValueError."""
    builder = MODELS.get(name)
    return builder(**{k: v for k, v in kwargs.items() if v is not None})
