"""``trajpool predict CHECKPOINT_OR_RUN_DIR [MORE …] --tracks FILE [--at FRAME] [--vehicles IDS] --out FILE``."""

from __future__ import annotations

import argparse
import sys

from trajpool.cli import positive_int
from trajpool.commands.prepare import add_location_arguments, checked_location
from trajpool.errors import InputError


def _ints(text: str, what: str) -> list[int]:
    try:
        return [int(v) for v in text.replace(" ", "").split(",") if v]
    except ValueError:
        raise InputError(f"--{what}", f"expected comma-separated integers, got {text!r}") from None


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", nargs="+", help="a run folder (its best.pt) or a checkpoint file; several "
                                                      "runs of one model (other seeds): their ensemble")
    parser.add_argument("--tracks", required=True, help="a track file any reader understands (NGSIM text/CSV, …)")
    parser.add_argument("--at", default=None,
                        help="frame(s) t to predict from, comma-separated, in the file's own frame numbers (highD: "
                             "25 Hz; with --frame trajpool: 10 Hz) (default: the last frame of each recording)")
    parser.add_argument("--vehicles", default=None, help="vehicle ids, comma-separated (default: every vehicle)")
    parser.add_argument("--format", dest="fmt", default=None, help="force the reader (default: detected)")
    add_location_arguments(parser, "us101 or i80 (lane roles), when the file name does not say")
    parser.add_argument("--out", required=True, help="output file, .json (nested) or .parquet (one row per step)")
    parser.add_argument("--frame", choices=("source", "trajpool"), default="source",
                        help="source: positions, covariances and frame numbers in the file's own units, axes and "
                             "frames (NGSIM: feet, Local_X/Local_Y, Frame_ID; highD: its metres, x/y and 25 Hz "
                             "frames); trajpool: metres, x lateral, y along travel, 10 Hz frames (default: source)")
    parser.add_argument("--top-k", dest="top_k", type=positive_int, default=None, metavar="K",
                        help="only the K most probable modes of each prediction (default: every mode)")
    parser.add_argument("--point-only", action="store_true",
                        help="only the point prediction: the most probable mode's mean, no covariances")
    parser.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N (default: cpu)")
    parser.add_argument("--map", dest="lane_map", default=None, metavar="FILE",
                        help="a lane map (trajpool map) for a model with the lane context, instead of the one the "
                             "run was trained with (default: the run's lane_map.npz)")
    parser.add_argument("--bf16", action="store_true",
                        help="bfloat16 autocast: 2-3x faster on a CPU; the most probable mode within ~5 cm of "
                             "float32, unlikely modes can be off by metres (default: float32)")
    parser.add_argument("--threads", type=positive_int, default=None,
                        help="torch threads (1 is fastest on a busy CPU; default: torch's choice)")


def run(args: argparse.Namespace) -> int:
    # heavy imports when the command runs (trajpool --help stays fast)
    import torch

    from trajpool.predict import predict_file

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    at = _ints(args.at, "at") if args.at is not None else None
    vehicles = _ints(args.vehicles, "vehicles") if args.vehicles is not None else None
    result = predict_file(args.checkpoint, args.tracks, args.out, at=at, vehicles=vehicles, fmt=args.fmt,
                          location=checked_location(args), bf16=args.bf16, lane_map=args.lane_map, frame=args.frame,
                          top_k=args.top_k, point_only=args.point_only, device=args.device)
    skipped = f", {len(result.skipped)} asked-for pair(s) skipped (see 'skipped')" if result.skipped else ""
    print(f"wrote {len(result)} prediction(s) × {result.probs.shape[1]} mode(s) in {result.coordinates} coordinates "
          f"({result.units}) to {args.out}{skipped}", file=sys.stdout)
    return 0
