"""What shaped a dataset, a run and a result: small integers bumped by hand when behaviour changes.

A prepared dataset records ``DATA_VERSIONS`` in its ``meta.json`` (``"versions"``); a training run
records ``CODE_VERSIONS`` and its dataset's versions in ``config.json``; every results file records
both. Anything that reuses earlier work (``demo``, ``benchmark``) compares the recorded versions
with these and rebuilds, or refuses with the command that rebuilds, when they differ: a table never
mixes numbers made by two versions of the code.

Bump a number in the same commit as the change it describes:
- ``format``: the on-disk layout of a dataset (``data/dataset.py``, written by ``data/prepare.py``);
- ``cleaning``: which rows ``data/cleaning.py`` keeps, drops or fills;
- ``labels``: the maneuver labels and evaluation classes (``data/labels.py``);
- ``heading``: the stored per-row heading (``data/heading.py``), an input of Polar and Polar-Vr;
- ``speed``: the stored per-row speed (``data/speeds.py``: recorded, or fitted to the positions where
  the recorded one is differenced noise) and the Deo reader's derived speed and accel;
- ``features``: how ``data/batch.py`` turns tracks into model inputs and targets (3: the lane context
  read from the dataset's lane map);
- ``models``: the model code (``models/``), including the constant-velocity baseline;
- ``training``: the training loop and its checkpoint choice (``train/``);
- ``evaluation``: the metrics (``evaluate/``; 3: intervals over training seeds and vehicles, AUROC
  intervals, class-wise calibration; 4: the lane-change phases and detection; 5: the point conventions;
  6: the scene metrics, which the benchmark computes and reuses with every evaluation).
"""

from __future__ import annotations

from typing import Any, Mapping

DATA_VERSIONS: dict[str, int] = {"format": 2, "cleaning": 2, "labels": 2, "heading": 2, "speed": 1}
CODE_VERSIONS: dict[str, int] = {"features": 3, "models": 3, "training": 3, "evaluation": 6}
# what shapes a trained run's weights (``evaluation`` shapes only the results computed from them, so a
# change of the metrics re-evaluates runs but never retrains them)
RUN_VERSIONS: dict[str, int] = {k: CODE_VERSIONS[k] for k in ("features", "models", "training")}


def all_versions() -> dict[str, dict[str, int]]:
    """Both tables, as results files record them."""
    return {"data": dict(DATA_VERSIONS), "code": dict(CODE_VERSIONS)}


def stale_keys(recorded: Mapping[str, Any] | None, current: Mapping[str, int]) -> list[str]:
    """Names whose recorded version differs from ``current`` (all of them when nothing was recorded,
    i.e. the work predates versioning)."""
    if not isinstance(recorded, Mapping):
        return sorted(current)
    return sorted(k for k, v in current.items() if recorded.get(k) != v)


def describe_stale(recorded: Mapping[str, Any] | None, current: Mapping[str, int]) -> str:
    """A short phrase for an error message, e.g. ``heading 1 → 2, labels 1 → 2`` or ``no versions recorded``."""
    if not isinstance(recorded, Mapping):
        return "no versions recorded (made before versioning)"
    return ", ".join(f"{k} {recorded.get(k, '—')} → {current[k]}" for k in stale_keys(recorded, current))
