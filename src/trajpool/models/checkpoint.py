"""The model-state format: one plain dict (tensors and Python types only, ``torch.load(weights_only=True)``).

A saved model records its name, config, representation, neighbourhood, the trajpool version and the
normalisation it was trained with; loading is strict and refuses anything that does not match with a
``CheckpointError`` that says what did not match. Run checkpoints hold one under ``"model"``
(``train/checkpoint.py``); a run folder is opened with ``trajpool.train.run.open_run``.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from trajpool import __version__
from trajpool.errors import CheckpointError
from trajpool.io import atomic_path, load_torch
from trajpool.models.protocol import TrajectoryPredictor
from trajpool.models.registry import MODELS, create_model

FORMAT_VERSION = 1


def model_state(model: TrajectoryPredictor) -> dict[str, Any]:
    """The model as a plain dict: name, config, representation, neighbourhood, version, normalisation
    and the state dict (tensors detached and moved to CPU)."""
    return {
        "format": "trajpool-model",
        "format_version": FORMAT_VERSION,
        "trajpool_version": __version__,
        "name": model.name,
        "config": asdict(model.config),
        "representation": model.representation,
        "neighbourhood": model.neighbourhood,
        "maneuvers": bool(model.maneuvers),
        "normalization": {"mean": model.in_mean.detach().cpu().clone(), "std": model.in_std.detach().cpu().clone()},
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
    }


def is_model_state(obj: Any) -> bool:
    """Whether a loaded file is a bare model state (``save_model``), not a file that holds one."""
    return isinstance(obj, dict) and "state_dict" in obj and "name" in obj


def model_from_state(state: dict[str, Any]) -> TrajectoryPredictor:
    """Rebuild a model from ``model_state`` output; strict: raises CheckpointError on any mismatch."""
    if not isinstance(state, dict) or state.get("format") != "trajpool-model":
        raise CheckpointError("not a trajpool model checkpoint (no 'format': 'trajpool-model' entry)")
    version = state.get("format_version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise CheckpointError(f"checkpoint format version {version!r} is newer than this trajpool "
                              f"(reads ≤ {FORMAT_VERSION}, trajpool {__version__}); "
                              f"it was written by trajpool {state.get('trajpool_version')}")
    name = state.get("name")
    if not isinstance(name, str) or name not in MODELS:
        raise CheckpointError(f"checkpoint is for unknown model {name!r}; known: {', '.join(MODELS.names())}")
    stored = dict(state.get("config") or {})
    stored.pop("representation", None)  # recorded by older versions; the model's own, compared below
    try:
        model = create_model(name, stored)
    except (TypeError, ValueError, KeyError) as exc:
        raise CheckpointError(f"checkpoint config does not fit model {name!r}: {exc}") from None
    for key, built in (("representation", model.representation), ("neighbourhood", model.neighbourhood)):
        if state.get(key) != built:
            raise CheckpointError(f"checkpoint {key} {state.get(key)!r} does not match model {name!r} "
                                  f"built from its config ({built!r})")
    sd = state.get("state_dict")
    if not isinstance(sd, dict):
        raise CheckpointError("checkpoint has no state_dict")
    expected = model.state_dict()
    missing = sorted(set(expected) - set(sd))
    unexpected = sorted(set(sd) - set(expected))
    if missing or unexpected:
        parts = ([f"missing keys: {', '.join(missing)}"] if missing else []) + \
                ([f"unexpected keys: {', '.join(unexpected)}"] if unexpected else [])
        raise CheckpointError(f"checkpoint weights do not match model {name!r}: {'; '.join(parts)}")
    wrong = [f"{k} {tuple(sd[k].shape)} vs {tuple(v.shape)}" for k, v in expected.items()
             if tuple(sd[k].shape) != tuple(v.shape)]
    if wrong:
        raise CheckpointError(f"checkpoint weights do not match model {name!r}: shape of {', '.join(wrong)}")
    model.load_state_dict(sd, strict=True)
    model.eval()
    return model


def save_model(model: TrajectoryPredictor, path: str | Path) -> None:
    """Write ``model_state(model)`` atomically."""
    with atomic_path(path) as tmp:
        torch.save(model_state(model), tmp)


def load_model(path: str | Path, map_location: str | torch.device = "cpu") -> TrajectoryPredictor:
    """Load a model file written by ``save_model``, or any checkpoint file holding one under ``"model"``."""
    state = load_torch(path, map_location)
    if isinstance(state, dict) and "model" in state and isinstance(state["model"], dict):
        state = state["model"]
    try:
        return model_from_state(state)
    except CheckpointError as exc:
        raise CheckpointError(f"{path}: {exc}") from None
