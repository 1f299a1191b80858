"""Run checkpoints: one dict, written atomically, loadable with ``torch.load(weights_only=True)``.

A run checkpoint holds the model (``trajpool.models.checkpoint.model_state``: name, config,
normalisation, weights), the optimizer, the scheduler (None: the recipe has none), the loop position
(epoch, phase, step, steps done in the epoch), early-stopping state, what ``best.pt`` holds
(``"best"``: phase, epoch, step, partial, validation loss), the resolved train and feature configs, the
code and dataset versions (``"versions"``, ``"dataset_versions"``), and the torch / numpy / python RNG
states as tensors and lists (no pickled objects). In ``best.pt``, ``"phase"`` is the phase its model
was trained in (the loop position may already have moved on to the next phase).
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from trajpool import __version__
from trajpool.errors import CheckpointError
from trajpool.io import atomic_path

FORMAT = "trajpool-run"
FORMAT_VERSION = 1


def rng_state(device: torch.device | None = None) -> dict[str, Any]:
    """The torch, CUDA (when used), numpy and python RNG states as tensors / plain lists."""
    np_state = np.random.get_state()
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
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the user's to fix
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: expected a checkpoint dict, found {type(state).__name__}")
    if state.get("format") != FORMAT:
        if "state_dict" in state and "name" in state:  # a bare model_state dict
            return {"format": "model", "model": state}
        raise CheckpointError(f"{path}: not a trajpool run checkpoint (format {state.get('format')!r})")
    if int(state.get("format_version", 0)) > FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format {state['format_version']} is newer than this "
                              f"trajpool ({__version__}) understands; upgrade trajpool")
    return state


def find_checkpoint(path: str | Path, name: str = "best.pt") -> Path:
    """A run folder → its ``name`` checkpoint (``best.pt`` for evaluation); a file → itself."""
    path = Path(path)
    if path.is_dir():
        candidate = path / name
        if not candidate.is_file():
            raise CheckpointError(f"{path}: run folder has no {name} (has the run finished an epoch?)")
        return candidate
    if not path.exists():
        raise CheckpointError(f"{path}: no such run folder or checkpoint")
    return path


def training_record(state: dict[str, Any], run_dir: Path) -> dict[str, Any]:
    """How far the run behind a checkpoint trained: ``{"phase", "nll_phase_ran", "stop_reason", "epochs",
    "steps", "best_epoch", "seed"}`` from the checkpoint state and the run's ``summary.json`` (each null
    where not recorded: older runs, a bare model file). Evaluations carry it, so a score never hides a
    run whose NLL phase never ran."""
    import json

    summary: dict[str, Any] = {}
    try:
        obj = json.loads((Path(run_dir) / "summary.json").read_text())
        summary = obj if isinstance(obj, dict) else {}
    except (OSError, ValueError):
        pass
    ran = summary.get("nll_phase_ran")
    phase = state.get("phase")
    config = state.get("config") if isinstance(state.get("config"), dict) else {}
    return {"phase": phase if isinstance(phase, str) else None,
            "nll_phase_ran": ran if isinstance(ran, bool) else None,
            **{k: summary.get(k) for k in ("stop_reason", "epochs", "steps", "best_epoch")},
            "seed": config.get("seed")}
