"""Where each lateral mode puts the vehicle: the maneuver-conditioned decoder, read on lane changes.

For the samples of one lateral class (left or right changes) of a split whose track reaches t + 5 s,
the mean lateral position x at 5 s of the keep, left and right modes (each with the sample's true
longitudinal maneuver) against the truth's, overall and by the ego's speed at t. A decoder that uses
the maneuver moves its left mode left of its keep mode and its right mode right of it; one that
ignores it puts all three together. On the training split this measures what training taught (not
what transfers).

    .venv/bin/python scripts/mode_spread.py RUN [RUN …] --data out/benchmark/data-15minx4 \\
        [--split train] [--samples 3000] [--json OUT.json]

RUN is a run folder (its ``best.pt``) or a checkpoint. Prints one markdown table; ``--json`` also
writes the numbers.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
import torch

from trajpool.constants import FUT_LEN, LAT_NAMES, LON_NAMES
from trajpool.data.batch import BatchAssembler
from trajpool.data.dataset import open_dataset
from trajpool.evaluate.evaluate import predictions
from trajpool.features import feature_config_for
from trajpool.io import write_json_atomic
from trajpool.models.checkpoint import load_model

SPEED_BANDS = ((0.0, 8.0), (8.0, 16.0), (16.0, float("inf")))  # m/s: stop-and-go, slow, free flow
STEP_5S = FUT_LEN - 1  # the last future step: t + 5 s


def mode_spread(model: Any, dataset: Any, split: str = "train", samples: int = 3000,
                seed: int = 0) -> dict[str, Any]:
    """{class: {"n", "truth", "modes": {lat name: mean x at 5 s}, "bands": [{"speed", "n", "truth",
    "modes"}]}} for the left and right samples of ``split`` (at most ``samples`` of each, drawn with
    ``seed``; "n" counts those whose track reaches t + 5 s, the only ones averaged); x in metres about O,
    positive to the right."""
    if not getattr(model, "maneuvers", False):
        raise ValueError(f"model {getattr(model, 'name', model)!r} has no maneuver module: it has one mode, "
                         "there is no spread to measure")
    assembler = BatchAssembler(dataset, feature_config_for(model))
    indices = dataset.split_indices(split)
    lat = np.asarray(dataset.samples["lat"])[indices]
    rng = np.random.default_rng(seed)
    out: dict[str, Any] = {}
    for cls in (1, 2):
        chosen = indices[lat == cls]
        if len(chosen) == 0:
            continue
        chosen = np.sort(rng.choice(chosen, min(len(chosen), samples), replace=False))
        xs, truth, speed = [], [], []
        for _, batch, pred in predictions(model, assembler, chosen, batch_size=512):
            mean = pred.mean_xy  # (B, 9, 25, 2), mode = lat * 3 + lon
            rows = torch.arange(len(batch.lon))
            lon = len(LON_NAMES)
            x_5s = torch.stack([mean[rows, m * lon + batch.lon, STEP_5S, 0] for m in range(len(LAT_NAMES))], 1)
            valid = batch.fut_mask[:, STEP_5S]
            xs.append(x_5s[valid].numpy())
            truth.append(batch.fut_xy[valid, STEP_5S, 0].numpy())
            speed.append(batch.ego_speed[valid].numpy())
        x, t, v = np.concatenate(xs), np.concatenate(truth), np.concatenate(speed)
        if len(x) == 0:
            continue
        entry = _summary(x, t, np.ones(len(x), bool))
        entry["bands"] = [{"speed": [lo, hi], **_summary(x, t, (v >= lo) & (v < hi))}
                          for lo, hi in SPEED_BANDS if ((v >= lo) & (v < hi)).any()]
        out[LAT_NAMES[cls]] = entry
    return out


def _summary(x: np.ndarray, truth: np.ndarray, sel: np.ndarray) -> dict[str, Any]:
    """The samples ``sel``: their number, the truth's mean x and each lateral mode's mean x."""
    return {"n": int(sel.sum()), "truth": float(truth[sel].mean()),
            "modes": {name: float(x[sel, m].mean()) for m, name in enumerate(LAT_NAMES)}}


def _markdown(name: str, spread: dict[str, Any]) -> list[str]:
    lines = []
    for cls, entry in spread.items():
        for label, e in [("all", entry)] + [(f"{b['speed'][0]:g}–{b['speed'][1]:g} m/s", b) for b in entry["bands"]]:
            m = e["modes"]
            lines.append(f"| {name} | {cls} | {label} | {e['n']} | {e['truth']:+.2f} | {m['keep']:+.2f} | "
                         f"{m['left'] - m['keep']:+.2f} | {m['right'] - m['keep']:+.2f} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", help="run folders (best.pt) or checkpoints")
    parser.add_argument("--data", required=True, help="prepared dataset folder")
    parser.add_argument("--split", default="train")
    parser.add_argument("--samples", type=int, default=3000, help="at most this many samples per class")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, help="also write the numbers here")
    args = parser.parse_args(argv)
    dataset = open_dataset(args.data)
    print("| run | class | ego speed | samples | truth x at 5 s (m) | keep mode | left − keep | right − keep |")
    print("|---|---|---|---|---|---|---|---|")
    results = {}
    for run in args.runs:
        path = Path(run)
        model = load_model(path / "best.pt" if path.is_dir() else path)
        results[run] = mode_spread(model, dataset, args.split, args.samples, args.seed)
        print("\n".join(_markdown(path.name if path.is_file() else str(path), results[run])), flush=True)
    if args.json:
        write_json_atomic(args.json, {"data": str(args.data), "split": args.split, "runs": results})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
