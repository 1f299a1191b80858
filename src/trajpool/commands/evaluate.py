"""``trajpool evaluate``: metrics of a trained run (or of ``cv``) on a split of a prepared dataset.

Besides the metrics, the result says how far the run trained (``"training"``: the checkpoint's phase,
whether the NLL phase ever ran, why training stopped) and warns when a model whose maneuver heads or
predicted uncertainty are learnt in the NLL phase is scored without that phase ever having run.
With ``--scenes`` the result also holds ``scenes`` (``evaluate/scenes.py``), computed first so that a split
without any scene is refused before the long pass.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from trajpool.cli import non_negative_int, positive_int
from trajpool.errors import TrajpoolError
from trajpool.formatting import fmt
from trajpool.io import write_json_atomic

if TYPE_CHECKING:
    from trajpool.models.ensemble import Ensemble
    from trajpool.models.protocol import TrajectoryPredictor


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("target", metavar="RUN_DIR_or_CHECKPOINT", nargs="+",
                        help="a run folder (its best.pt is used), a checkpoint file, or `cv`; several runs of "
                             "one model (other seeds) are evaluated as one deep ensemble (models/ensemble.py)")
    parser.add_argument("--data", required=True, help="prepared dataset folder")
    parser.add_argument("--split", default="test", choices=("train", "val", "test"), help="the split evaluated")
    parser.add_argument("--horizon", default="deo", choices=("deo", "bucket"),
                        help="deo: error at exactly 1, 2, …, 5 s (default); bucket: the seed paper's "
                             "mean of the five per-step RMSEs inside each second")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")
    parser.add_argument("--stride", type=positive_int, default=1, metavar="K",
                        help="evaluate the keep samples at every K-th frame only (every merge, left and right "
                             "sample is always evaluated; \"overall\" reweights the keep samples)")
    parser.add_argument("--bootstrap", type=non_negative_int, default=1000, metavar="N",
                        help="vehicle-bootstrap resamples for the 95 %% RMSE intervals (0: no intervals)")
    parser.add_argument("--ci-seed", type=non_negative_int, default=0, metavar="S",
                        help="seed of the bootstrap resamples")
    parser.add_argument("--errors", metavar="FILE",
                        help="also write the per-sample squared errors (.npz) for paired comparisons "
                             "(default: not written)")
    parser.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N: where the model runs")
    parser.add_argument("--batch-size", type=positive_int, default=512, metavar="B",
                        help="samples per forward pass (memory, not the result)")
    parser.add_argument("--out", metavar="FILE", help="also write the JSON object to FILE (default: printed only)")
    parser.add_argument("--scenes", action="store_true",
                        help="also score the vehicles of one frame together (the result's \"scenes\": minSADE and "
                             "minSFDE of the joint modes, overlap rate of the most likely futures; "
                             "docs/reference.md §7)")
    parser.add_argument("--scene-stride", type=positive_int, default=50, metavar="K",
                        help="with --scenes: a scene at every frame t ≡ 0 mod K (50: every 5 s)")
    parser.add_argument("--joint", choices=("product", "collision_free"), default="product",
                        help="with --scenes: the scene distribution whose joint modes are scored: the product of "
                             "each vehicle's marginals, or it conditioned on no two vehicles' futures overlapping "
                             "(evaluate/consistency.py)")


class Target(NamedTuple):
    model: TrajectoryPredictor | Ensemble
    features: Any  # the run's FeatureConfig; None for a baseline (evaluated with the model's own)
    source: str  # checkpoint path or model name
    training: dict[str, Any] | None  # ``train.run.Run.training`` of a run, None for a baseline


def load_target(target: str | list[str]) -> Target:
    """The model, its feature settings, a description and its training record for a run folder,
    checkpoint or untrained model name; for several run folders or checkpoints, their ensemble (its
    training record is the members' list)."""
    # heavy imports when the command runs (trajpool --help stays fast)
    from trajpool.models import MODELS, create_model
    from trajpool.train.run import load_ensemble, open_run

    if isinstance(target, list):
        if len(target) == 1:
            return load_target(target[0])
        ensemble, features, runs = load_ensemble(target)
        return Target(ensemble, features, ", ".join(str(r.checkpoint) for r in runs),
                      {"members": [r.training for r in runs]})
    path = Path(target)
    if not path.exists() and target in MODELS:
        model = create_model(target)
        if model.trainable:
            raise TrajpoolError(f"model {target!r} must be trained first: trajpool train --model {target} …; "
                                f"then evaluate the run folder")
        return Target(model, None, target, None)
    run = open_run(path)
    return Target(run.model, run.features, str(run.checkpoint), run.training)


def training_warnings(model: TrajectoryPredictor | Ensemble, training: dict[str, Any] | None) -> list[str]:
    """A warning when the model learns maneuvers or its uncertainty in the NLL phase and that phase never
    ran (``nll_phase_ran`` false, or unrecorded and the checkpoint is from the MSE phase); for an
    ensemble, one per member that never ran it."""
    # heavy imports when the command runs (trajpool --help stays fast)
    from trajpool.models.ensemble import Ensemble

    if isinstance(model, Ensemble) and training is not None:
        return [f"ensemble member {i}: {w}" for i, (m, t) in enumerate(zip(model.models, training["members"]))
                for w in training_warnings(m, t)]
    if training is None or not model.trainable:
        return []
    ran = training.get("nll_phase_ran")
    never = ran is False or (ran is None and training.get("phase") == "mse")
    if not never:
        return []
    what = "maneuver recognition and predicted uncertainty" if model.maneuvers \
        else "predicted uncertainty"
    stop = training.get("stop_reason")
    return [f"the NLL training phase of this run never ran{f' (stopped: {stop})' if stop else ''}: its {what} "
            "were never trained, so its NLL, maneuver accuracy and mode choice are not meaningful; train it "
            "longer (at least one NLL epoch)"]


def render(result: dict[str, Any]) -> str:
    """A compact human-readable view of the result object."""
    stride = f"stride {result['stride']}"
    if result.get("keep_weight", 1.0) != 1.0:
        stride += f" on keep samples (their weight in overall {result['keep_weight']:.2f})"
    lines = [f"warning: {w}" for w in result.get("warnings") or []]
    lines += [f"model {result['model']} · split {result['split']} · horizon {result['horizon']} · {stride}",
              f"{'subset':<8} {'n':>8}  RMSE (m) 1 2 3 4 5 s{'':<8} NLL (nats) 1–5 s{'':<14} ADE   FDE   minADE minFDE"]
    for name, s in result["subsets"].items():
        if s["n"] == 0:
            lines.append(f"{name:<8} {'n = 0':>8}  —")
            continue
        lines.append(f"{name:<8} {s['n']:>8}  " + " ".join(f"{fmt(v):>5}" for v in s["rmse"]) + "   "
                     + " ".join(f"{fmt(v):>5}" for v in s["nll"]) + "   "
                     + " ".join(f"{fmt(s[k]):>5}" for k in ("ade", "fde", "min_ade", "min_fde")))
    axes = [(name, e) for name, e in result["subsets"].items() if e["n"] and "rmse_lat" in e]
    if axes:  # results written before the field have no such lines
        lines.append("RMSE lateral (x) | longitudinal (y), m, 1 2 3 4 5 s:")
        lines += [f"{name:<8} " + " ".join(f"{fmt(v):>5}" for v in e["rmse_lat"]) + "  | "
                  + " ".join(f"{fmt(v):>5}" for v in e["rmse_lon"]) for name, e in axes]
    boot = result.get("bootstrap") or {}
    if boot.get("resamples"):
        lines.append(f"RMSE 95 % interval (± half-width; {boot['resamples']} vehicle resamples, seed {boot['seed']}):")
        for name, s in result["subsets"].items():
            if s["n"] == 0:
                continue
            half = [None if c is None else (c[1] - c[0]) / 2 for c in s.get("rmse_ci") or []]
            split = f" of {s['n_split']}" if s.get("n_split") not in (None, s["n"]) else ""
            lines.append(f"{name:<8} " + " ".join(f"±{fmt(h):>5}" for h in half)
                         + f"   {s['n']}{split} samples, {s.get('vehicles', '—')} vehicles")
    acc = result.get("maneuver_accuracy")
    if acc:
        lines.append(f"maneuver accuracy: lateral {fmt(acc['lat'])}, longitudinal {fmt(acc['lon'])}")
    lines += maneuver_lines(result.get("maneuver_metrics"))
    lines += scene_lines(result.get("scenes"))
    return "\n".join(lines)


def scene_lines(scenes: dict[str, Any] | None) -> list[str]:
    """The scene block: how many scenes, minSADE / minSFDE of the K joint modes and the overlap rates,
    each with its 95 % interval."""
    if not isinstance(scenes, dict) or not scenes.get("n_scenes"):
        return []

    def cell(value: float | None, ci: list[float] | None) -> str:
        return fmt(value) + (f" [{fmt(ci[0])}, {fmt(ci[1])}]" if ci else "")

    per = scenes["vehicles_per_scene"]
    ks = [str(k) for k in scenes["K"]]
    rate, rate_ci = scenes["overlap_rate"], scenes["overlap_rate_ci"]
    return [f"scenes: {scenes['n_scenes']} frames t ≡ 0 mod {scenes['stride']} ({scenes['stride'] / 10:g} s apart), "
            f"{fmt(per['mean'], 1)} vehicles each (max {per['max']}); joint modes = product of each vehicle's "
            f"{scenes['modes']} mode{'s' if scenes['modes'] != 1 else ''}"
            + (", conditioned on no overlap" if scenes.get("joint_name") == "collision_free" else "")
            + f", K = {', '.join(ks)}",
            "  " + " · ".join(f"minSADE_{k} {cell(scenes['minSADE'][k], scenes['minSADE_ci'][k])}" for k in ks)
            + " · " + " · ".join(f"minSFDE_{k} {cell(scenes['minSFDE'][k], scenes['minSFDE_ci'][k])}" for k in ks)
            + " m",
            f"  overlap of the most likely futures: scenes {cell(rate['scenes'], rate_ci['scenes'])}, neighbouring "
            f"pairs {cell(rate['pairs'], rate_ci['pairs'])}; recorded futures: scenes {fmt(rate['recorded_scenes'])}, "
            f"pairs {fmt(rate['recorded_pairs'])}"]


def maneuver_lines(metrics: dict[str, Any] | None) -> list[str]:
    """One line per maneuver head: recall of each class (at the point prediction's decision), its
    one-vs-rest AUROC and the head's ECE — what accuracy hides when nearly every sample is keep."""
    if not isinstance(metrics, dict):
        return []
    lines = []
    for key, title in (("lat", "lateral"), ("lon", "longitudinal")):
        head = metrics.get(key)
        if not isinstance(head, dict):
            continue
        recall, area = head.get("recall") or {}, head.get("auroc") or {}
        lines.append(f"{title:<12} recall " + " ".join(f"{k} {fmt(v)}" for k, v in recall.items())
                     + " · AUROC " + " ".join(f"{k} {fmt(v)}" for k, v in area.items())
                     + f" · ECE {fmt(head.get('ece'))}")
    return lines


def run(args: argparse.Namespace) -> int:
    # heavy imports when the command runs (trajpool --help stays fast)
    from trajpool.data.dataset import open_dataset, require_current
    from trajpool.evaluate.evaluate import evaluate_model, evaluate_scenes

    target = load_target(args.target)
    dataset = open_dataset(args.data)
    require_current(dataset)
    scenes = None
    if args.scenes:  # first: a split without a scene is refused before the long pass
        scenes, _ = evaluate_scenes(target.model, dataset, args.split, stride=args.scene_stride,
                                    batch_size=args.batch_size, device=args.device, feature_config=target.features,
                                    bootstrap=args.bootstrap, ci_seed=args.ci_seed, joint=args.joint)
    elif args.joint != "product":
        raise TrajpoolError("--joint chooses the joint modes of the scene metrics: give --scenes with it")
    result, errors = evaluate_model(target.model, dataset, args.split, args.horizon, stride=args.stride,
                                    batch_size=args.batch_size, device=args.device,
                                    feature_config=target.features,
                                    bootstrap=args.bootstrap, ci_seed=args.ci_seed, return_errors=True)
    result["checkpoint"] = target.source
    result["ensemble"] = args.target if len(args.target) > 1 else None
    result["data"] = str(args.data)
    result["training"] = target.training
    result["warnings"] = training_warnings(target.model, target.training)
    if scenes is not None:
        result["scenes"] = scenes
    if args.errors:
        errors.save(args.errors)
        result["errors_file"] = str(args.errors)
    if args.out:
        write_json_atomic(args.out, result)
    print(json.dumps(result, allow_nan=False) if args.json else render(result), file=sys.stdout)
    return 0
