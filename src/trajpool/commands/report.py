"""``trajpool report RUN_OR_BENCHMARK_DIR [--out DIR] [--data DATASET]``: HTML report + PNG figures."""

from __future__ import annotations

import argparse


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("folder", metavar="RUN_OR_BENCHMARK_DIR",
                        help="a run folder (trajpool train) or a benchmark folder (trajpool benchmark)")
    parser.add_argument("--out", default=None, help="output folder (default: RUN_OR_BENCHMARK_DIR/report)")
    parser.add_argument("--data", default=None,
                        help="prepared dataset for the scene pictures (default: the one in the run's config)")
    parser.add_argument("--no-scenes", action="store_true", help="skip the scene pictures (no model is run)")
    parser.add_argument("--scene-model", default=None,
                        help="run label or model name whose scenes to draw (default: best overall RMSE at 5 s)")
    parser.add_argument("--scene-samples", type=int, default=2048, metavar="N",
                        help="test samples searched for typical and worst cases (shared between classes)")


def run(args: argparse.Namespace) -> int:
    # heavy imports when the command runs (trajpool --help stays fast)
    from trajpool.report.build import write_report

    path = write_report(args.folder, args.out, data=args.data, scenes=not args.no_scenes,
                        scene_model=args.scene_model, max_scene_samples=args.scene_samples)
    print(f"report: {path}")
    print(f"figures: {path.parent / 'figures'}")
    return 0
