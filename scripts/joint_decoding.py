"""Product of the marginals against collision-free joint modes, paired on the same scenes (docs/results.md,
"Scenes: futures that fit together").

For the runs given (training seeds of one variant), one scene pass each over a split's scenes
(``evaluate/scenes.py``), then the scene numbers twice from the same predictions: with the product of
the vehicles' marginals (``joint=product``, what ``trajpool evaluate --scenes`` reports) and with it
conditioned on no overlap (``collision_free``, ``evaluate/consistency.py``). Printed per statistic: both
values, the paired difference with its 95 % two-level interval (seeds, then scenes: the same draws for
both), and the per-vehicle RMSE at 5 s of the most probable joint mode (the marginal model's own point
prediction under ``product``).

    .venv/bin/python scripts/joint_decoding.py RUN [RUN …] --data DS [--split test] [--stride 50] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from trajpool.data.batch import BatchAssembler
from trajpool.data.dataset import open_dataset
from trajpool.evaluate.consistency import collision_free
from trajpool.evaluate.evaluate import predictions
from trajpool.evaluate.resampling import percentile_interval
from trajpool.evaluate.scenes import (
    JOINT_K,
    RATES,
    collect,
    join_batches,
    require_scenes,
    resampled_statistics,
    scene_errors,
    scene_groups,
)
from trajpool.formatting import fmt
from trajpool.train.run import open_run

NAMES = [f"minSADE_{k}" for k in JOINT_K] + [f"minSFDE_{k}" for k in JOINT_K] + [f"overlap_{r}" for r in RATES]


def first_modes(joint_modes):
    """``joint_modes`` that also keeps, scene after scene, the most probable joint mode it returned, so the
    RMSE column scores exactly the joint mode whose overlaps the scene numbers count."""
    kept: list[np.ndarray] = []

    def wrapped(part, origin, length, width, k):
        modes = joint_modes(part, origin, length, width, k)
        kept.append(modes[0])
        return modes

    return wrapped, kept


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--data", required=True)
    parser.add_argument("--split", default="test")
    parser.add_argument("--stride", type=int, default=50)
    parser.add_argument("--bootstrap", type=int, default=1000)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    ds = open_dataset(args.data)
    groups = require_scenes(scene_groups(ds, args.split, args.stride))
    product, free, rmse = [], [], {"product": [], "collision_free": []}
    seconds = 0.0
    for run_dir in args.runs:
        run = open_run(run_dir)
        with torch.no_grad():
            batches = predictions(run.model, BatchAssembler(ds, run.features), groups.index, batch_size=512)
            kept = join_batches([collect(pred, batch, modes=True) for _, batch, pred in batches])
        product.append(scene_errors(ds, groups, kept, JOINT_K))
        joint_modes, chosen = first_modes(collision_free)
        start = time.perf_counter()
        free.append(scene_errors(ds, groups, kept, JOINT_K, "collision_free", joint_modes))
        seconds += time.perf_counter() - start
        rows = np.arange(len(kept["fde"]))
        for key, choice in (("product", kept["log_weights"].argmax(1)), ("collision_free", np.concatenate(chosen))):
            rmse[key].append(math.sqrt(float(np.mean(kept["fde"][rows, choice] ** 2))))
    p_point, p_boot = resampled_statistics(product, args.bootstrap)
    f_point, f_boot = resampled_statistics(free, args.bootstrap)
    diff_ci = percentile_interval(f_boot - p_boot, 0.95)
    n_vehicles = int(groups.sizes.sum())
    print(f"{len(args.runs)} run(s), {args.split} of {args.data}: {len(groups)} scenes, {n_vehicles} vehicles; "
          f"resolution {seconds / len(args.runs):.1f} s per run")
    table: dict[str, dict] = {}
    for i, name in enumerate(NAMES):
        table[name] = {"product": float(p_point[i]), "collision_free": float(f_point[i]),
                       "difference": float(f_point[i] - p_point[i]), "difference_ci": [float(v) for v in diff_ci[i]]}
        print(f"  {name:26s} product {fmt(p_point[i], 3)}  collision-free {fmt(f_point[i], 3)}  "
              f"Δ {fmt(f_point[i] - p_point[i], 3)} [{fmt(diff_ci[i][0], 3)}, {fmt(diff_ci[i][1], 3)}]")
    for key, values in rmse.items():
        print(f"  RMSE at 5 s of the most probable joint mode, {key}: {fmt(float(np.mean(values)))} "
              f"(seeds {', '.join(fmt(v) for v in values)})")
    if args.json:
        Path(args.json).write_text(json.dumps({"scenes": len(groups), "vehicles": n_vehicles, "runs": args.runs,
                                               "statistics": table, "rmse_5s": rmse}, indent=1) + "\n")


if __name__ == "__main__":
    main()
