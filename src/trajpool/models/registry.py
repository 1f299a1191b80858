"""The model registry: a name → an entry function → one builder (timm style).

``create_model(name, config, **kwargs)`` builds the registered model ``name`` from a ``ModelConfig``
(or a dict of its fields, e.g. a checkpoint's) with ``kwargs`` over it; keyword arguments that are
``None`` are ignored, so a command-line default of ``None`` never overrides a model default. Every
model's ``config`` is its resolved ``ModelConfig``, so ``create_model(model.name, model.config)``
rebuilds it.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any, Callable, Mapping

from trajpool.models.config import ModelConfig
from trajpool.models.protocol import TrajectoryPredictor
from trajpool.registry import Registry

MODELS: Registry[Callable[..., TrajectoryPredictor]] = Registry("model")  # entries take a ModelConfig


def create_model(name: str, config: ModelConfig | Mapping[str, Any] | None = None,
                 **kwargs: Any) -> TrajectoryPredictor:
    """Build the registered model ``name``; unknown or invalid arguments raise ValueError."""
    builder = MODELS.get(name)
    base = asdict(config) if isinstance(config, ModelConfig) else dict(config or {})
    base.update({k: v for k, v in kwargs.items() if v is not None})
    return builder(ModelConfig.from_dict(base))
