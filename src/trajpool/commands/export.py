"""``trajpool export CHECKPOINT --to torchscript|onnx [--out FILE] [-v]``.

``--to`` names the output format; ``--format`` (its name before, when ``prepare`` and ``predict`` already
used ``--format`` for the input reader) still works, with a deprecation warning. The ONNX exporter's
own log lines are shown with ``-v`` only.
"""

from __future__ import annotations

import argparse
import logging

log = logging.getLogger(__name__)

FORMATS = ("torchscript", "onnx")  # trajpool.export.FORMATS (imported only when the command runs)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", help="a run folder (its best.pt) or a checkpoint file")
    to = parser.add_mutually_exclusive_group(required=True)
    to.add_argument("--to", dest="fmt", choices=FORMATS, help="the output format")
    to.add_argument("--format", dest="old_fmt", choices=FORMATS, help="deprecated: the same as --to")
    parser.add_argument("--out", default=None,
                        help="output file (default: <model>.pt / <model>.onnx beside the checkpoint)")
    parser.epilog = "-v also shows the ONNX exporter's own log (some 1,600 lines for one model)."


def run(args: argparse.Namespace) -> int:
    # heavy imports when the command runs (trajpool --help stays fast)
    from trajpool.export import OUTPUT_NAMES, export_run, input_names
    from trajpool.train.run import open_run

    fmt = args.fmt or args.old_fmt
    if args.old_fmt:
        log.warning("trajpool export: --format is deprecated here (prepare and predict read it as the input "
                    "format); use --to %s", fmt)
    opened = open_run(args.checkpoint)
    out = export_run(opened, fmt, args.out, verbose=bool(getattr(args, "verbose", False)))
    inputs = input_names(opened.model, opened.features.frame)
    print(f"wrote {out} ({fmt}): inputs {', '.join(inputs)} → outputs {', '.join(OUTPUT_NAMES)}")
    return 0
