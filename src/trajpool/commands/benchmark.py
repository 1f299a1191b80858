"""``trajpool benchmark``: the benchmark stage (``trajpool.benchmark.run_benchmark``) from the command line.

Every variant of a recipe (``--recipe``, default the paper's: its variants plus vlstm and cv) on one
dataset with the same budget, once per training seed; Tables I–III with intervals. The layout of DIR
is described in ``trajpool.benchmark``.
"""

from __future__ import annotations

import argparse
import shlex
import sys

from trajpool.benchmark import BenchmarkSpec, run_benchmark, variant_config
from trajpool.cli import accept_overrides, non_negative_int, positive_int
from trajpool.commands.train import refuse_small_dataset
from trajpool.errors import TrajpoolError
from trajpool.recipes import DEFAULT


def _seeds(text: str) -> tuple[int, ...]:
    try:
        seeds = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise TrajpoolError(f"--seeds: expected comma-separated integers ≥ 0 such as 0,1,2, got {text!r}") from None
    if any(s < 0 for s in seeds):
        raise TrajpoolError(f"--seeds: every seed must be ≥ 0, got {text}")
    return seeds


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="prepared dataset folder")
    parser.add_argument("--out", required=True, metavar="DIR", help="benchmark folder (runs are reused from it)")
    parser.add_argument("--epochs", type=positive_int, metavar="N",
                        help="epochs per model (split MSE:NLL 5:3; default 8)")
    parser.add_argument("--max-steps", type=positive_int, metavar="N",
                        help="optimizer steps per model at most (default: no limit)")
    parser.add_argument("--stride", type=positive_int, default=1, metavar="K", help="training sample stride")
    parser.add_argument("--eval-stride", type=positive_int, default=1, metavar="K",
                        help="keep samples of the test split every K-th frame (reweighted in 'overall'); "
                             "every merge, left and right sample is always evaluated (default 1: all)")
    parser.add_argument("--recipe", default=DEFAULT, metavar="NAME|FOLDER",
                        help="the variants and their settings: configs/NAME/ (paper: the paper's recipe; trajpool: "
                             f"the demo's) or a folder of <variant>.toml files over a recipe.toml (default {DEFAULT})")
    parser.add_argument("--models", metavar="a,b,...",
                        help="variants of the recipe to run (default all: the stems of its <variant>.toml files)")
    parser.add_argument("--seed", type=non_negative_int, default=0,
                        help="one training seed (runs in runs/<variant>/)")
    parser.add_argument("--seeds", metavar="a,b,...",
                        help="train every variant once per seed (runs in runs/<variant>/seed<k>/); the tables "
                             "show the mean over seeds, results/<variant>.json adds seeds and rmse_std "
                             "(default: --seed alone)")
    parser.add_argument("--ensemble", action="store_true",
                        help="also evaluate each trained variant's seeds as one deep ensemble "
                             "(results/<variant>_ens<N>.json; in ratio_to_cv and the paired comparisons against "
                             "its variant and cv; needs --seeds with at least 2)")
    parser.add_argument("--bootstrap", type=non_negative_int, default=1000, metavar="N",
                        help="bootstrap resamples (over vehicles) of the intervals and paired tests (0: none)")
    parser.add_argument("--ci-seed", type=non_negative_int, default=0, metavar="S",
                        help="seed of the bootstrap resamples")
    parser.add_argument("--test-data", nargs="+", default=[], metavar="DS",
                        help="other prepared datasets to evaluate every variant on (never trained on): "
                             "cross/<DS folder name>/ holds their results and tables, with the ratio to CV "
                             "(default: none)")
    parser.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N: where every model trains and runs")
    parser.add_argument("--threads", type=positive_int,
                        help="torch threads per model (default: as train, all cores on a CPU)")
    parser.add_argument("overrides", nargs="*", metavar="key=value",
                        help="TrainConfig overrides for every model, after the recipe's files; SCOPE:key=value for the "
                             "variants or representations in SCOPE (cartesian:frame=moving, csp,sgan:lr=1e-3)")
    accept_overrides(parser)  # also after --test-data A B: its list ends at the first override


def spec_from_args(args: argparse.Namespace) -> BenchmarkSpec:
    variants = tuple(m.strip() for m in (args.models or "").split(",") if m.strip())  # (): every variant
    seeds = _seeds(args.seeds) if args.seeds else (args.seed,)
    command = "trajpool " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:] else "(python API)"
    return BenchmarkSpec(data=args.data, out=args.out, recipe=args.recipe, variants=variants, seeds=seeds,
                         seed_dirs=bool(args.seeds), epochs=args.epochs, max_steps=args.max_steps, stride=args.stride,
                         eval_stride=args.eval_stride, device=args.device, threads=args.threads,
                         overrides=tuple(args.overrides), test_data=tuple(args.test_data), bootstrap=args.bootstrap,
                         ci_seed=args.ci_seed, ensemble=args.ensemble, command=command)


def run(args: argparse.Namespace) -> int:
    spec = spec_from_args(args)
    for variant in spec.variants:  # before anything trains: a dataset too small for any of them
        if not spec.resolved_recipe.is_baseline(variant):
            cfg = variant_config(spec, variant, spec.seeds[0])
            refuse_small_dataset(cfg.data, cfg.batch_size, cfg.stride)
    report = run_benchmark(spec)
    print(report["text"], file=sys.stdout)
    return 0
