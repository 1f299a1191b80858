"""``trajpool export CHECKPOINT --format torchscript|onnx [--out FILE]``."""

from __future__ import annotations

import argparse


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", help="a run folder (its best.pt) or a checkpoint file")
    parser.add_argument("--format", dest="fmt", required=True, choices=("torchscript", "onnx"))
    parser.add_argument("--out", default=None,
                        help="output file (default: <model>.pt / <model>.onnx beside the checkpoint)")


def run(args: argparse.Namespace) -> int:
    from trajpool.export import INPUT_NAMES, OUTPUT_NAMES, export_checkpoint

    out = export_checkpoint(args.checkpoint, args.fmt, args.out)
    print(f"wrote {out} ({args.fmt}): inputs {', '.join(INPUT_NAMES)} → outputs {', '.join(OUTPUT_NAMES)}")
    return 0
