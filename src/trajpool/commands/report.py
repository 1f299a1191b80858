"""``trajpool report RUN_OR_BENCHMARK_DIR [--out DIR] [--data DATASET]``: HTML report + PNG figures."""

from __future__ import annotations

import argparse

from trajpool.cli import positive_int


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("folder", metavar="RUN_OR_BENCHMARK_DIR",
                        help="a run folder (trajpool train) or a benchmark folder (trajpool benchmark)")
    parser.add_argument("--out", default=None, help="output folder (default: RUN_OR_BENCHMARK_DIR/report)")
    parser.add_argument("--data", default=None,
                        help="prepared dataset for the scene pictures and for evaluating a run here "
                             "(default: the one in the run's or the benchmark's config)")
    parser.add_argument("--no-scenes", action="store_true", help="skip the scene pictures (no model is run)")
    parser.add_argument("--scene-model", default=None,
                        help="variant or model name whose scenes to draw (default: the best with maneuver "
                             "recognition at 5 s)")
    parser.add_argument("--scene-samples", type=positive_int, default=2048, metavar="N",
                        help="test samples searched for typical and worst cases (shared between classes)")
    parser.add_argument("--no-evaluate", action="store_true",
                        help="never evaluate here: a run folder without physics baselines shows only what it holds")
    parser.add_argument("--eval-stride", type=positive_int, default=None, metavar="K",
                        help="when a run is evaluated here: keep samples every K-th frame, reweighted (default: "
                             "its own evaluation's stride, else 50; every lane-change sample is evaluated)")


def run(args: argparse.Namespace) -> int:
    # heavy imports when the command runs (trajpool --help stays fast)
    from trajpool.errors import TrajpoolError
    from trajpool.report.build import write_report

    if args.eval_stride is not None and args.eval_stride < 1:
        raise TrajpoolError(f"--eval-stride must be ≥ 1, got {args.eval_stride}")
    path = write_report(args.folder, args.out, data=args.data, scenes=not args.no_scenes,
                        scene_model=args.scene_model, max_scene_samples=args.scene_samples,
                        evaluate=not args.no_evaluate, eval_stride=args.eval_stride)
    print(f"report: {path}")
    print(f"figures: {path.parent / 'figures'}")
    return 0
