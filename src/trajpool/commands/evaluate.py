"""``trajpool evaluate``: metrics of a trained run (or of ``cv``) on a split of a prepared dataset."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from trajpool.errors import TrajpoolError


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("target", metavar="RUN_DIR_or_CHECKPOINT",
                        help="a run folder (its best.pt is used), a checkpoint file, or `cv`")
    parser.add_argument("--data", required=True, help="prepared dataset folder")
    parser.add_argument("--split", default="test", choices=("train", "val", "test"))
    parser.add_argument("--horizon", default="deo", choices=("deo", "bucket"),
                        help="deo: error at exactly 1, 2, …, 5 s (default); bucket: the seed paper's "
                             "mean of the five per-step RMSEs inside each second")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")
    parser.add_argument("--stride", type=int, default=1, metavar="K", help="every K-th frame of the split")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--batch-size", type=int, default=512)
    parser.add_argument("--out", metavar="FILE", help="also write the JSON object to FILE")


def load_target(target: str) -> tuple[Any, dict[str, Any] | None, str]:
    """(model, stored feature config or None, description) for a run folder, checkpoint or model name."""
    from trajpool.models import MODELS, create_model
    from trajpool.models.checkpoint import model_from_state
    from trajpool.train.checkpoint import find_checkpoint, load_checkpoint

    path = Path(target)
    if not path.exists() and target in MODELS:
        model = create_model(target)
        if getattr(model, "trainable", True):
            raise TrajpoolError(f"model {target!r} must be trained first: trajpool train --model {target} …; "
                                f"then evaluate the run folder")
        return model, None, target
    from trajpool.errors import CheckpointError
    from trajpool.runtime_checks import check_checkpoint_features

    ckpt_path = find_checkpoint(path)
    state = load_checkpoint(ckpt_path)
    try:
        model = model_from_state(state.get("model"))
    except CheckpointError as exc:
        raise CheckpointError(f"{ckpt_path}: {exc}") from None
    check_checkpoint_features(model, state.get("feature_config"), ckpt_path)
    return model, state.get("feature_config"), str(ckpt_path)


def render(result: dict[str, Any]) -> str:
    """A compact human-readable view of the result object."""
    fmt = lambda v: "—" if v is None else f"{v:.2f}"  # noqa: E731
    lines = [f"model {result['model']} · split {result['split']} · horizon {result['horizon']} "
             f"· stride {result['stride']}",
             f"{'subset':<8} {'n':>8}  RMSE (m) 1 2 3 4 5 s{'':<8} NLL (nats) 1–5 s{'':<14} ADE   FDE   minADE minFDE"]
    for name, s in result["subsets"].items():
        if s["n"] == 0:
            lines.append(f"{name:<8} {'n = 0':>8}  —")
            continue
        lines.append(f"{name:<8} {s['n']:>8}  " + " ".join(f"{fmt(v):>5}" for v in s["rmse"]) + "   "
                     + " ".join(f"{fmt(v):>5}" for v in s["nll"]) + "   "
                     + " ".join(f"{fmt(s[k]):>5}" for k in ("ade", "fde", "min_ade", "min_fde")))
    acc = result.get("maneuver_accuracy")
    if acc:
        lines.append(f"maneuver accuracy: lateral {fmt(acc['lat'])}, longitudinal {fmt(acc['lon'])}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from trajpool.data.store import open_dataset
    from trajpool.evaluate.evaluate import evaluate_model, feature_config_for
    from trajpool.io import write_json_atomic

    if args.stride < 1:
        raise TrajpoolError("--stride must be ≥ 1")
    model, stored, source = load_target(args.target)
    dataset = open_dataset(args.data)
    result = evaluate_model(model, dataset, args.split, args.horizon, stride=args.stride,
                            batch_size=args.batch_size, device=args.device,
                            feature_config=feature_config_for(model, stored))
    result["checkpoint"] = source
    result["data"] = str(args.data)
    if args.out:
        write_json_atomic(args.out, result)
    print(json.dumps(result, allow_nan=False) if args.json else render(result), file=sys.stdout)
    return 0
