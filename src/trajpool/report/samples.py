"""Pick the scenes to draw: per evaluation class, a typical (median final error) and the worst test sample.

Lane markings come from the dataset's cleaned tracks: the lane centre of each (recording, lane) is the
median lateral position of the rows in that lane, and the markings lie half-way between centres.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from trajpool.constants import CLASS_NAMES
from trajpool.data.batch import BatchAssembler
from trajpool.data.dataset import open_dataset
from trajpool.evaluate.evaluate import predictions
from trajpool.report.scene import LANE_WIDTH, SceneSample, final_errors, pick_samples
from trajpool.train.run import open_run

log = logging.getLogger(__name__)


def lane_markings(dataset) -> dict[int, np.ndarray]:
    """recording → sorted lateral positions (m) of its lane markings, from the median x of every lane."""
    rec = np.asarray(dataset.tracks["recording"])
    lane = np.asarray(dataset.tracks["lane"]).astype(np.int64)
    x = np.asarray(dataset.tracks["x"])
    out: dict[int, np.ndarray] = {}
    for r in np.unique(rec):
        sel = rec == r
        lanes = np.unique(lane[sel])
        centres = np.sort([float(np.median(x[sel][lane[sel] == ln])) for ln in lanes])  # a handful of lanes
        if len(centres) == 0:
            continue
        gaps = np.diff(centres)
        width = float(np.median(gaps)) if len(gaps) else LANE_WIDTH
        mids = (centres[1:] + centres[:-1]) / 2
        out[int(r)] = np.concatenate(([centres[0] - width / 2], mids, [centres[-1] + width / 2]))
    return out


def _subset(indices: np.ndarray, cls: np.ndarray, max_samples: int) -> np.ndarray:
    """At most ``max_samples`` indices, shared evenly between the classes (rare ones kept whole)."""
    if len(indices) <= max_samples:
        return indices
    per = max(1, max_samples // len(CLASS_NAMES))
    keep = []
    for c in range(len(CLASS_NAMES)):
        idx = indices[cls == c]
        if len(idx) > per:
            idx = idx[np.linspace(0, len(idx) - 1, per).astype(np.int64)]
        keep.append(idx)
    return np.sort(np.concatenate(keep))


def scene_samples(checkpoint: str | Path, data: str | Path, split: str = "test", max_samples: int = 2048,
                  batch_size: int = 512) -> dict[str, dict[str, Any]]:
    """class name → {"chosen", "worst": SceneSample, "chosen_error", "worst_error": metres}."""
    run = open_run(checkpoint)
    model = run.model
    dataset = open_dataset(data)
    assembler = BatchAssembler(dataset, run.features)
    indices = dataset.split_indices(split)
    cls_all = np.asarray(dataset.labels["cls"])
    indices = _subset(indices, cls_all[indices], max_samples)
    chunks = predictions(model, assembler, indices, batch_size=batch_size)
    errors = [final_errors(pred, batch) for _, batch, pred in chunks]
    err = np.concatenate(errors) if errors else np.zeros(0)
    picked = pick_samples(err, cls_all[indices])
    marks = lane_markings(dataset)
    rows = np.asarray(dataset.samples["row"])
    names = [r.name for r in dataset.recordings]
    out: dict[str, dict[str, Any]] = {}
    for name, pos in picked.items():
        chosen = np.array([indices[pos["chosen"]], indices[pos["worst"]]], dtype=np.int64)
        [(_, batch, pred)] = predictions(model, assembler, chosen, batch_size=len(chosen))
        keys = dataset.sample_keys(chosen)
        samples = []
        for i, index in enumerate(chosen):
            row = rows[index]
            rec = int(keys["recording"][i])
            bounds = marks.get(rec)
            rel = None if bounds is None else bounds - float(dataset.tracks["x"][row])
            key = (names[rec] if 0 <= rec < len(names) else str(rec), int(keys["vehicle"][i]), int(keys["frame"][i]))
            samples.append(SceneSample.from_batch(batch, pred, i, lane_bounds=rel, key=key))
        out[name] = {"chosen": samples[0], "worst": samples[1], "chosen_error": float(err[pos["chosen"]]),
                     "worst_error": float(err[pos["worst"]])}
    log.info("scene samples from %d %s samples: %s", len(indices), split,
             ", ".join(f"{k} worst {v['worst_error']:.1f} m" for k, v in out.items()))
    return out
