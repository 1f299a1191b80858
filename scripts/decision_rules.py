"""Which mode should be the point prediction? Decision rules measured on trained runs (docs/results.md,
"Why a recognised lane change does not become a lane-change trajectory").

For each run, one pass over a split (keep samples thinned as in evaluation and reweighted in *overall*)
collects every mode's position at 3 s and 5 s, the heads' probabilities and the truth; the rules are
then scored on the same samples, per class, as RMSE at 3 / 5 s with its lateral part:

- ``deo``: the most probable of the nine modes (the headline convention);
- ``prior^a``: the lateral maneuver argmax_k log p_k − a log π_k (π the training split's lateral label
  frequencies: a = 1 is the Bayes decision for balanced classes), the most probable longitudinal one;
- ``far5``: a lane-change mode whenever the head's probability of a direction exceeds the threshold
  that 5 % of the split's keep samples exceed (the detector of ``maneuver_metrics.lat.detection``);
- ``mixture_mean`` and ``true_lateral_mode`` (reads the label): as ``evaluate/conventions.py``.

    .venv/bin/python scripts/decision_rules.py RUN [RUN …] --split val [--data DS] [--stride 50] [--json out.json]

Choices are made on the validation split and development sets, never on the test split.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import torch

from trajpool.constants import CLASS_NAMES
from trajpool.data.batch import BatchAssembler
from trajpool.data.dataset import open_dataset
from trajpool.evaluate.evaluate import predictions
from trajpool.evaluate.samples import stratified_indices
from trajpool.formatting import fmt
from trajpool.train.run import open_run

STEPS = (14, 24)  # 3 s, 5 s
SUBSETS = ("overall",) + CLASS_NAMES


def collect(run_dir: str, data: str | None, split: str, stride: int) -> dict[str, np.ndarray]:
    """Every mode's (x, y) at 3 / 5 s (n, 9, 2, 2), the mixture mean there (n, 2, 2), P(lat) (n, 3),
    log P(mode) (n, 9), truth (n, 2, 2) NaN where masked, class and lateral label; the keep weight."""
    run = open_run(run_dir)
    ds = open_dataset(data or run.data)
    idx, keep_weight = stratified_indices(ds, split, stride)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("modes", "mix", "plat", "logw", "fut", "cls", "lat")}
    with torch.no_grad():
        for _, batch, pred in predictions(run.model, BatchAssembler(ds, run.features), idx, batch_size=512):
            if pred.num_modes != 9 or pred.lat_logits is None:
                raise SystemExit(f"{run_dir}: the rules need the nine maneuver modes and heads")
            fut = torch.where(batch.fut_mask[..., None], batch.fut_xy, torch.nan)[:, STEPS]
            parts["modes"].append(pred.mean_xy.float()[:, :, STEPS].numpy())
            parts["mix"].append(pred.mixture_xy.float()[:, STEPS].numpy())
            parts["plat"].append(torch.softmax(pred.lat_logits.float(), -1).numpy())
            parts["logw"].append(pred.log_weights.float().numpy())
            parts["fut"].append(fut.float().numpy())
            parts["cls"].append(batch.cls.numpy())
            parts["lat"].append(batch.lat.numpy())
    out = {k: np.concatenate(v) for k, v in parts.items()}
    out["keep_weight"] = np.array(keep_weight)
    train = ds.split_indices("train")
    out["prior"] = np.bincount(np.asarray(ds.samples["lat"])[train], minlength=3) / len(train)
    return out


def points(c: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """(n, 2, 2) point at 3 / 5 s of each rule."""
    n = len(c["cls"])
    rows = np.arange(n)
    logw = c["logw"].reshape(n, 3, 3)
    best_lon = logw.max(1).argmax(1)  # lon of the most probable lon marginal (the heads are independent)

    def mode(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
        return c["modes"][rows, lat * 3 + lon]

    out = {"deo": c["modes"][rows, c["logw"].argmax(1)], "mixture_mean": c["mix"],
           "true_lateral_mode": mode(c["lat"], logw[rows, c["lat"]].argmax(1))}
    for a in (0.5, 1.0):
        out[f"prior^{a:g}"] = mode((np.log(c["plat"]) - a * np.log(c["prior"])).argmax(1), best_lon)
    keep = c["cls"] == 0
    th = np.array([np.inf] + [np.quantile(c["plat"][keep, k], 0.95) for k in (1, 2)])
    ratio = c["plat"] / th
    lat = np.where(ratio[:, 1:].max(1) > 1, 1 + ratio[:, 1:].argmax(1), 0)
    out["far5"] = mode(lat, best_lon)
    return out


def score(point: np.ndarray, c: dict[str, np.ndarray]) -> dict[str, dict[str, list[float | None]]]:
    """{subset: {"rmse": [3 s, 5 s], "rmse_lat": [...]}}; keep reweighted in overall."""
    d = point - c["fut"]  # (n, 2, 2)
    w = np.where(c["cls"] == 0, float(c["keep_weight"]), 1.0)
    out = {}
    for s, name in enumerate(SUBSETS):
        sel = np.ones(len(w), bool) if s == 0 else c["cls"] == s - 1
        ww = w if s == 0 else np.ones(len(w))
        entry: dict[str, list[float | None]] = {"rmse": [], "rmse_lat": []}
        for k in range(2):
            for key, sq in (("rmse", (d[:, k] ** 2).sum(-1)), ("rmse_lat", d[:, k, 0] ** 2)):
                ok = sel & np.isfinite(sq)
                total = ww[ok].sum()
                entry[key].append(math.sqrt(float((sq[ok] * ww[ok]).sum() / total)) if total > 0 else None)
        out[name] = entry
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--data", default=None, help="dataset (default: each run's own)")
    parser.add_argument("--split", default="val")
    parser.add_argument("--stride", type=int, default=50, help="keep samples every K-th frame (default 50)")
    parser.add_argument("--json", default=None, help="write every number here")
    args = parser.parse_args()
    table: dict[str, dict] = {}
    for run in args.runs:
        c = collect(run, args.data, args.split, args.stride)
        table[run] = {rule: score(p, c) for rule, p in points(c).items()}
        print(f"{run} ({args.split}, {len(c['cls'])} samples): RMSE 3 / 5 s (lateral 3 / 5 s), m")
        for rule, per in table[run].items():
            cells = [f"{s} {fmt(e['rmse'][0])}/{fmt(e['rmse'][1])} ({fmt(e['rmse_lat'][0])}/{fmt(e['rmse_lat'][1])})"
                     for s, e in per.items()]
            print(f"  {rule:18s} " + "  ".join(cells))
    if args.json:
        Path(args.json).write_text(json.dumps(table, indent=1) + "\n")


if __name__ == "__main__":
    main()
