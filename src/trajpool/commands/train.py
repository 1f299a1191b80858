"""``trajpool train``: train one model on a prepared dataset (``trajpool.train.train``).

Its settings: TrainConfig's defaults ← a recipe's files (``--recipe NAME --model VARIANT``:
``configs/NAME/recipe.toml`` ← ``VARIANT.toml``) or one TOML file (``--config``, or ``--recipe FILE``)
← ``key=value`` overrides ← explicit flags. ``--model`` is a model's name (slstm, …), or without
``--config`` a variant of the recipe (``--recipe``, default paper): every variant that ``trajpool
benchmark`` trains, ``trajpool train`` trains alike.
"""

from __future__ import annotations

import argparse
import sys

from trajpool.cli import accept_overrides, non_negative_int, positive_int
from trajpool.data.dataset import open_dataset
from trajpool.data.prepare import too_small_to_train
from trajpool.errors import TrajpoolError
from trajpool.models import MODELS
from trajpool.recipes import DEFAULT, Recipe, find_recipe
from trajpool.train import train
from trajpool.train.config import TrainConfig, load_train_config, split_epochs


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", help="prepared dataset folder (trajpool prepare; default: the config's data=)")
    parser.add_argument("--model", help="a model name (slstm, csp, sgan, polar, polar_vr, vlstm) or a variant of the "
                                         f"recipe (polar_vr_nomaneuver: --recipe, default {DEFAULT}; default: the "
                                         "config's model, polar_vr)")
    parser.add_argument("--recipe", metavar="NAME|FILE",
                        help="with --model VARIANT: configs/NAME/recipe.toml ← VARIANT.toml (paper, trajpool; or a "
                             "folder); a .toml file: that file, as --config (default: a variant name reads the "
                             f"{DEFAULT} recipe, a model name TrainConfig's defaults, the paper's settings)")
    parser.add_argument("--config", metavar="FILE",
                        help="TOML config, e.g. configs/paper/polar_vr.toml (default: none)")
    parser.add_argument("overrides", nargs="*", metavar="key=value",
                        help="config overrides (fields of trajpool.train.config.TrainConfig), e.g. lr=5e-4 stride=5")
    parser.add_argument("--out", metavar="RUN_DIR", help="run folder to create (required, or out= in the config)")
    parser.add_argument("--epochs", type=positive_int, metavar="N",
                        help="total epochs, split between the MSE and NLL phases in the config's ratio "
                             "(at least one NLL epoch: 1 → 0+1, 2 → 1+1, 3 → 2+1, 8 → 5+3; default: the config's, "
                             "5 + 3)")
    parser.add_argument("--max-steps", type=positive_int, metavar="N",
                        help="stop after N optimizer steps (smoke runs; default: no limit)")
    parser.add_argument("--resume", metavar="RUN_DIR",
                        help="continue the run in RUN_DIR from its last.pt (default: a new run)")
    parser.add_argument("--device", help="cpu (default), cuda or cuda:N")
    parser.add_argument("--amp", action="store_true", help="bfloat16 mixed precision (CUDA only)")
    parser.add_argument("--stride", type=positive_int, metavar="K",
                        help="use every K-th frame as a training sample (default: the config's, 1)")
    parser.add_argument("--seed", type=non_negative_int,
                        help="seed for torch, numpy, python and the sampler (default: the config's, 0)")
    accept_overrides(parser)


def recipe_variant(args: argparse.Namespace) -> tuple[Recipe, str] | None:
    """The recipe and variant that ``--recipe`` / ``--model`` name, or None where ``--model`` is a plain
    model name (as with ``--config``, and without ``--recipe`` for a registered model)."""
    if args.recipe and args.config:
        raise TrajpoolError("give --recipe or --config, not both")
    if args.config or (not args.recipe and (args.model is None or args.model in MODELS.names())):
        return None
    recipe = find_recipe(args.recipe or DEFAULT)
    if not recipe.path.is_dir():  # one TOML file: read as --config, --model a plain model name
        return recipe, recipe.path.stem
    if args.model is None:
        raise TrajpoolError(f"--recipe {args.recipe}: name the variant with --model "
                            f"(one of {', '.join(recipe.variants())})")
    if args.model not in recipe.variants():
        models = "" if args.recipe else f"neither a model ({', '.join(MODELS.names())}) nor "
        raise TrajpoolError(f"--model {args.model}: {models}a variant of recipe {recipe.name} "
                            f"({', '.join(recipe.variants())})")
    return recipe, args.model


def build_config(args: argparse.Namespace) -> TrainConfig:
    """Defaults ← the recipe's files or --config file ← key=value overrides ← explicit flags."""
    chosen = recipe_variant(args)
    named_variant = chosen is not None and chosen[0].path.is_dir()  # --model named the variant, not a model
    flags: list[str] = []
    for key, value in (("data", args.data), ("model", None if named_variant else args.model), ("out", args.out),
                       ("device", args.device), ("max_steps", args.max_steps), ("stride", args.stride),
                       ("seed", args.seed)):
        if value is not None:
            flags.append(f"{key}={value}")
    if args.amp:
        flags.append("amp=true")

    def load(extra: list[str]) -> TrainConfig:
        overrides = list(args.overrides) + flags + extra
        if chosen is not None:
            return chosen[0].config(chosen[1], overrides)
        try:
            return load_train_config(args.config, overrides)
        except (ValueError, FileNotFoundError) as exc:
            raise TrajpoolError(str(exc)) from None

    cfg = load([])
    if args.epochs is not None:
        try:
            mse, nll = split_epochs(args.epochs, cfg.mse_epochs, cfg.nll_epochs)
        except ValueError as exc:
            raise TrajpoolError(str(exc)) from None
        cfg = load([f"mse_epochs={mse}", f"nll_epochs={nll}"])
    if not cfg.data:
        raise TrajpoolError("--data DATASET is required (or give data=… in the config)")
    if cfg.seed < 0:  # seed=… among the overrides: numpy's generators refuse a negative seed
        raise TrajpoolError(f"seed must be ≥ 0, got {cfg.seed}")
    if args.out is None and not any(o.startswith("out=") for o in args.overrides):
        raise TrajpoolError("--out RUN_DIR is required")
    return cfg


def refuse_small_dataset(data: str, batch: int, stride: int) -> None:
    """Refuse a dataset whose training split cannot fill one batch, naming the split's size, the stride and
    the batch: no batch_size or stride mends a dataset that is too small (``data.prepare.too_small_to_train``)."""
    why = too_small_to_train(open_dataset(data), batch, stride)
    if why:
        raise TrajpoolError(why)


def run(args: argparse.Namespace) -> int:
    if args.resume:
        if args.data or args.model or args.recipe or args.config or args.overrides or args.epochs:
            raise TrajpoolError("--resume continues a run with its saved config; only --max-steps may be given")
        out = train(TrainConfig(max_steps=args.max_steps), resume=args.resume)
    else:
        cfg = build_config(args)
        refuse_small_dataset(cfg.data, cfg.batch_size, cfg.stride)
        out = train(cfg)
    print(out, file=sys.stdout)
    return 0
