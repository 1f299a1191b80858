"""``trajpool train``: train one model on a prepared dataset (``trajpool.train.train``)."""

from __future__ import annotations

import argparse
import sys

from trajpool.cli import accept_overrides
from trajpool.errors import TrajpoolError


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", help="prepared dataset folder (trajpool prepare)")
    parser.add_argument("--model", help="model name (slstm, csp, sgan, polar, polar_vr, vlstm)")
    parser.add_argument("--config", metavar="FILE", help="TOML config, e.g. configs/polar_vr.toml")
    parser.add_argument("overrides", nargs="*", metavar="key=value",
                        help="config overrides (fields of trajpool.train.config.TrainConfig), e.g. lr=5e-4 stride=5")
    parser.add_argument("--out", metavar="RUN_DIR", help="run folder to create")
    parser.add_argument("--epochs", type=int, metavar="N",
                        help="total epochs, split between the MSE and NLL phases in the config's ratio "
                             "(at least one NLL epoch: 1 → 0+1, 2 → 1+1, 3 → 2+1, 8 → 5+3)")
    parser.add_argument("--max-steps", type=int, metavar="N", help="stop after N optimizer steps (smoke runs)")
    parser.add_argument("--resume", metavar="RUN_DIR", help="continue the run in RUN_DIR from its last.pt")
    parser.add_argument("--device", help="cpu (default), cuda or cuda:N")
    parser.add_argument("--amp", action="store_true", help="bfloat16 mixed precision (CUDA only)")
    parser.add_argument("--stride", type=int, metavar="K", help="use every K-th frame as a training sample")
    parser.add_argument("--seed", type=int, help="seed for torch, numpy, python and the sampler")
    accept_overrides(parser)


def build_config(args: argparse.Namespace):
    """Defaults ← --config file ← key=value overrides ← explicit flags."""
    from trajpool.train.config import load_train_config, split_epochs

    flags: list[str] = []
    for key, value in (("data", args.data), ("model", args.model), ("out", args.out), ("device", args.device),
                       ("max_steps", args.max_steps), ("stride", args.stride), ("seed", args.seed)):
        if value is not None:
            flags.append(f"{key}={value}")
    if args.amp:
        flags.append("amp=true")
    try:
        cfg = load_train_config(args.config, list(args.overrides) + flags)
        if args.epochs is not None:
            mse, nll = split_epochs(args.epochs, cfg.mse_epochs, cfg.nll_epochs)
            cfg = load_train_config(args.config, list(args.overrides) + flags +
                                    [f"mse_epochs={mse}", f"nll_epochs={nll}"])
    except (ValueError, FileNotFoundError) as exc:
        raise TrajpoolError(str(exc)) from None
    if not cfg.data:
        raise TrajpoolError("--data DATASET is required (or give data=… in the config)")
    if args.out is None and not any(o.startswith("out=") for o in args.overrides):
        raise TrajpoolError("--out RUN_DIR is required")
    return cfg


def run(args: argparse.Namespace) -> int:
    from trajpool.train import TrainConfig, train

    if args.resume:
        if args.data or args.model or args.config or args.overrides or args.epochs:
            raise TrajpoolError("--resume continues a run with its saved config; only --max-steps may be given")
        out = train(TrainConfig(max_steps=args.max_steps), resume=args.resume)
    else:
        out = train(build_config(args))
    print(out, file=sys.stdout)
    return 0
