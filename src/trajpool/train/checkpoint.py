"""Run checkpoints: one dict, written atomically, loadable with ``torch.load(weights_only=True)``.

A run checkpoint holds the model (``trajpool.models.checkpoint.model_state``: name, config,
normalisation, weights), the optimizer, the scheduler (None: the recipe has none), the loop position
(epoch, phase, step, steps done in the epoch), early-stopping state, what ``best.pt`` holds
(``"best"``: phase, epoch, step, partial, validation loss), the resolved train and feature configs, the
code and dataset versions (``"versions"``, ``"dataset_versions"``), and the torch / numpy / python RNG
states as tensors and lists (no pickled objects). In ``best.pt``, ``"phase"`` is the phase its model
was trained in (the loop position may already have moved on to the next phase).

This module knows the run-checkpoint format only; the run folder around it (which checkpoint, its
summary and metrics, the model and features it holds) is ``trajpool.train.run``.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from trajpool import __version__
from trajpool.errors import CheckpointError
from trajpool.io import atomic_path, load_torch

FORMAT = "trajpool-run"
FORMAT_VERSION = 1


def rng_state(device: torch.device | None = None) -> dict[str, Any]:
    """The torch, CUDA (when used), numpy and python RNG states as tensors / plain lists."""
    np_state = np.random.get_state()  # legacy=True (the default): the 5-tuple, never the dict
    assert isinstance(np_state, tuple)
    py_state = random.getstate()
    out: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": {"name": str(np_state[0]), "keys": torch.from_numpy(np_state[1].astype(np.int64)),
                  "pos": int(np_state[2]), "has_gauss": int(np_state[3]), "cached_gaussian": float(np_state[4])},
        "python": {"version": int(py_state[0]), "state": list(py_state[1]), "gauss_next": py_state[2]},
    }
    if device is not None and device.type == "cuda":
        out["cuda"] = torch.cuda.get_rng_state(device)
    return out


def set_rng_state(state: dict[str, Any], device: torch.device | None = None) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state((n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    p = state["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss_next"]))
    if device is not None and device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> None:
    """Write ``state`` (plus format tags) to ``path`` atomically: a crash leaves the old file intact."""
    payload = {"format": FORMAT, "format_version": FORMAT_VERSION, "trajpool_version": __version__, **state}
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """A run checkpoint (``best.pt`` / ``last.pt``), checked for its format tag."""
    return run_state(load_torch(path), path)


def run_state(obj: Any, path: str | Path) -> dict[str, Any]:
    """``obj``, read from ``path``, as a run checkpoint: refused unless its format tag and version fit."""
    if not isinstance(obj, dict):
        raise CheckpointError(f"{path}: expected a checkpoint dict, found {type(obj).__name__}")
    if obj.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a trajpool run checkpoint (format {obj.get('format')!r})")
    if int(obj.get("format_version", 0)) > FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format {obj['format_version']} is newer than this "
                              f"trajpool ({__version__}) understands; upgrade trajpool")
    return obj
