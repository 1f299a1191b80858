"""A trained run, opened in one place: ``open_run(path) -> Run``.

A run folder (``trajpool train --out``) holds config.toml / config.json, metrics.jsonl, summary.json,
``best.pt`` and ``last.pt``. ``open_run`` takes such a folder (its ``best.pt``), a run checkpoint or a
bare model file (``models.checkpoint.save_model``); loads it safely (``weights_only``); rebuilds the
model (strictly, in eval mode); refuses feature settings recorded with it that do not fit the model
(``check_features``); and gives the ``FeatureConfig`` to feed the model with, the training config it
was trained with (flat keys of older runs in their nested place), its summary, metrics and how far it
trained (``Run.training``). evaluate, benchmark, predict, report and export all open runs with it.
``load_ensemble`` opens several runs of one model as one deep ensemble (``models/ensemble.py``).

Run and benchmark folders record the paths they point to (the dataset) relative to themselves
(``portable_path``) with the absolute path beside it, and read them back from wherever the folder is now
(``recorded_path``): a folder moved or copied with its dataset finds the copy, one moved alone the
original. Runs of older code recorded the path as given, relative to where they were started.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, Mapping, Sequence

from trajpool.config import resolve_aliases
from trajpool.data.dataset import LANE_MAP_FILE
from trajpool.data.lanes import LaneMap
from trajpool.errors import CheckpointError, TrajpoolError
from trajpool.features import FeatureConfig, feature_config_for, model_features
from trajpool.io import load_torch, read_jsonl
from trajpool.models.checkpoint import is_model_state, model_from_state
from trajpool.models.ensemble import Ensemble
from trajpool.models.protocol import TrajectoryPredictor
from trajpool.train.checkpoint import run_state
from trajpool.train.config import TrainConfig


@dataclass(frozen=True)
class Run:
    """One opened run (or model file)."""

    model: TrajectoryPredictor  # rebuilt from the checkpoint, in eval mode
    config: dict[str, Any]  # the training config it was trained with ({} for a bare model file)
    features: FeatureConfig  # what the model is fed with (``feature_config_for`` the recorded settings)
    checkpoint: Path  # the checkpoint file read
    folder: Path  # the folder that holds it
    summary: dict[str, Any] | None  # summary.json (None: not written, e.g. an interrupted run)
    phase: str | None  # the training phase of the checkpoint's model ("mse" | "nll"; None: not recorded)
    data_absolute: str | None = None  # the dataset's absolute path when trained; None: ``config["data"]`` is
    # relative to where the run was started (older code), not to the run folder

    @property
    def data(self) -> Path | None:
        """The dataset the run was trained on, found from where the run folder is now (``recorded_path``);
        None for a bare model file."""
        value = self.config.get("data")
        return run_dataset(value, self.folder, self.data_absolute) if isinstance(value, str) and value else None

    @cached_property
    def lane_map(self) -> LaneMap | None:
        """The lane map the run was trained with (its folder's ``lane_map.npz``); None without one (a bare
        model file, a run of older code)."""
        path = self.folder / LANE_MAP_FILE
        return LaneMap.load(path) if path.exists() else None

    @cached_property
    def metrics(self) -> list[dict[str, Any]]:
        """The records of the folder's metrics.jsonl ([] without one), read when first asked for."""
        return read_jsonl(self.folder / "metrics.jsonl")

    @property
    def training(self) -> dict[str, Any]:
        """How far the run trained: ``{"phase", "nll_phase_ran", "stop_reason", "epochs", "steps",
        "best_epoch", "seed"}``, each null where not recorded (older runs, a bare model file).
        Evaluations carry it, so a score never hides a run whose NLL phase never ran."""
        summary = self.summary or {}
        ran = summary.get("nll_phase_ran")
        return {"phase": self.phase, "nll_phase_ran": ran if isinstance(ran, bool) else None,
                **{k: summary.get(k) for k in ("stop_reason", "epochs", "steps", "best_epoch")},
                "seed": self.config.get("seed")}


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


def open_run(path: str | Path, checkpoint: str = "best.pt") -> Run:
    """The run in folder ``path`` (its ``checkpoint``), or in the checkpoint / model file ``path``."""
    file = find_checkpoint(path, checkpoint)
    obj = load_torch(file)
    state = {"model": obj} if is_model_state(obj) else run_state(obj, file)
    if not isinstance(state.get("model"), dict):
        raise CheckpointError(f"{file}: checkpoint holds no model state")
    try:
        model = model_from_state(state["model"])
    except CheckpointError as exc:
        raise CheckpointError(f"{file}: {exc}") from None
    config = state.get("config")
    config = resolve_aliases(TrainConfig, config) if isinstance(config, dict) else {}
    recorded = {**_table(config.get("features")), **_table(state.get("feature_config"))}
    check_features(model, recorded, file)
    try:
        features = feature_config_for(model, recorded)
    except ValueError as exc:  # a removed feature option (trajpool.removed)
        raise CheckpointError(f"{file}: {exc}") from None
    phase, absolute = state.get("phase"), state.get("data_absolute")
    return Run(model=model, config=config, features=features, checkpoint=file,
               folder=file.parent, summary=_read_json(file.parent / "summary.json"),
               phase=phase if isinstance(phase, str) else None,
               data_absolute=absolute if isinstance(absolute, str) else None)


def portable_path(path: str | Path, folder: str | Path) -> str:
    """``path`` as ``folder`` records it: relative to ``folder`` (POSIX separators), so that the two moved
    or copied together still find each other; absolute where no relative path exists (another drive)."""
    try:
        return Path(os.path.relpath(os.path.abspath(path), os.path.abspath(folder))).as_posix()
    except ValueError:
        return os.path.abspath(path)


def recorded_path(value: str | Path, folder: str | Path, absolute: str | None = None) -> Path:
    """A path that ``folder`` recorded with ``portable_path``, from where ``folder`` is now; ``absolute``
    (the path when it was recorded) where the relative one is gone: the folder moved without it."""
    path = Path(os.path.normpath(Path(folder) / value))  # an absolute value stays itself
    if not path.exists() and absolute and Path(absolute).exists():
        return Path(absolute)
    return path


def run_dataset(data: str, folder: str | Path, absolute: str | None) -> Path:
    """The dataset a run folder records: ``data`` of its config, relative to the folder, with
    ``data_absolute`` beside it (``recorded_path``); without that, a run of older code, as it was given."""
    return recorded_path(data, folder, absolute) if absolute else Path(data)


def same_path(a: str | Path, b: str | Path) -> bool:
    """Whether two paths name the same file or folder (symbolic links and ``..`` followed)."""
    return Path(a).resolve() == Path(b).resolve()


def load_ensemble(targets: Sequence[str], name: str | None = None) -> tuple[Ensemble, FeatureConfig, list[Run]]:
    """The ensemble of the runs (folders or checkpoints) ``targets``, their common feature settings and
    the runs."""
    runs = [open_run(t) for t in targets]
    try:
        ensemble = Ensemble([r.model for r in runs], name=name)
    except ValueError as err:
        raise TrajpoolError(f"{', '.join(map(str, targets))}: {err}") from err
    for target, run in zip(targets[1:], runs[1:]):
        if run.features != runs[0].features:
            raise TrajpoolError(f"{target}: its features ({run.features}) differ from {targets[0]}'s "
                                f"({runs[0].features}); an ensemble's members read the same batches")
    return ensemble, runs[0].features, runs


def check_features(model: TrajectoryPredictor, stored: Mapping[str, Any] | None, source: str | Path) -> None:
    """Refuse a checkpoint whose recorded feature settings do not fit the model rebuilt from it.

    ``stored``: the feature settings recorded with it (or None when it has none). The model's own
    representation and neighbourhood are what its weights expect.
    """
    if not stored:
        return
    for key, want in model_features(model).items():
        got = stored.get(key)
        if got is not None and got != want:
            raise CheckpointError(f"{source}: checkpoint was trained with {key}={got!r} features but its model "
                                  f"{model.name!r} takes {key}={want!r}; the checkpoint is inconsistent or from an "
                                  "incompatible trajpool version")


def _table(value: Any) -> dict[str, Any]:
    return dict(value) if isinstance(value, dict) else {}


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        obj = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return obj if isinstance(obj, dict) else None
