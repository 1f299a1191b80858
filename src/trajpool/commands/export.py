"""``trajpool export CHECKPOINT --format torchscript|onnx [--out FILE]``."""

from __future__ import annotations

import argparse


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", help="a run folder (its best.pt) or a checkpoint file")
    parser.add_argument("--format", dest="fmt", required=True, choices=("torchscript", "onnx"))
    parser.add_argument("--out", default=None,
                        help="output file (default: <model>.pt / <model>.onnx beside the checkpoint)")


def run(args: argparse.Namespace) -> int:
    # heavy imports when the command runs (trajpool --help stays fast)
    from trajpool.export import OUTPUT_NAMES, export_run, input_names
    from trajpool.train.run import open_run

    opened = open_run(args.checkpoint)
    out = export_run(opened, args.fmt, args.out)
    inputs = input_names(opened.model, opened.features.frame)
    print(f"wrote {out} ({args.fmt}): inputs {', '.join(inputs)} → outputs {', '.join(OUTPUT_NAMES)}")
    return 0
