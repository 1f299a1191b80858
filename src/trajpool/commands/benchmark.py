"""``trajpool benchmark``: the benchmark stage (``trajpool.benchmark.run_benchmark``) from the command line.

Every paper variant plus vlstm and cv on one dataset with the same budget, once per training seed;
Tables I–III with intervals. The layout of DIR is described in ``trajpool.benchmark``.
"""

from __future__ import annotations

import argparse
import shlex
import sys

from trajpool.benchmark import VARIANTS, BenchmarkSpec, run_benchmark  # noqa: F401  (VARIANTS: tests, configs)
from trajpool.cli import accept_overrides
from trajpool.errors import TrajpoolError


def _seeds(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise TrajpoolError(f"--seeds: expected comma-separated integers such as 0,1,2, got {text!r}") from None


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="prepared dataset folder")
    parser.add_argument("--out", required=True, metavar="DIR", help="benchmark folder (runs are reused from it)")
    parser.add_argument("--epochs", type=int, metavar="N", help="epochs per model (split MSE:NLL 5:3; default 8)")
    parser.add_argument("--max-steps", type=int, metavar="N", help="optimizer steps per model at most")
    parser.add_argument("--stride", type=int, default=1, metavar="K", help="training sample stride")
    parser.add_argument("--eval-stride", type=int, default=1, metavar="K",
                        help="keep samples of the test split every K-th frame (reweighted in 'overall'); "
                             "every merge, left and right sample is always evaluated (default 1: all)")
    parser.add_argument("--models", metavar="a,b,...", help=f"variants to run (default all: {','.join(VARIANTS)})")
    parser.add_argument("--seed", type=int, default=0, help="one training seed (runs in runs/<variant>/)")
    parser.add_argument("--seeds", metavar="a,b,...",
                        help="train every variant once per seed (runs in runs/<variant>/seed<k>/); the tables "
                             "show the mean over seeds, results/<variant>.json adds seeds and rmse_std")
    parser.add_argument("--ensemble", action="store_true",
                        help="also evaluate each trained variant's seeds as one deep ensemble "
                             "(results/<variant>_ens<N>.json; in ratio_to_cv and the paired comparisons against "
                             "its variant and cv; needs --seeds with at least 2)")
    parser.add_argument("--bootstrap", type=int, default=1000, metavar="N",
                        help="bootstrap resamples (over vehicles) of the intervals and paired tests (0: none)")
    parser.add_argument("--ci-seed", type=int, default=0, metavar="S", help="seed of the bootstrap resamples")
    parser.add_argument("--test-data", nargs="+", default=[], metavar="DS",
                        help="other prepared datasets to evaluate every variant on (never trained on): "
                             "cross/<DS folder name>/ holds their results and tables, with the ratio to CV")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int,
                        help="torch threads per model (default: as train, all cores on a CPU)")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="TrainConfig overrides for every model")
    accept_overrides(parser)  # also after --test-data A B: its list ends at the first override


def spec_from_args(args: argparse.Namespace) -> BenchmarkSpec:
    variants = tuple(VARIANTS) if not args.models else tuple(m.strip() for m in args.models.split(",") if m.strip())
    seeds = _seeds(args.seeds) if args.seeds else (args.seed,)
    command = "trajpool " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:] else "(python API)"
    return BenchmarkSpec(data=args.data, out=args.out, variants=variants, seeds=seeds, seed_dirs=bool(args.seeds),
                         epochs=args.epochs, max_steps=args.max_steps, stride=args.stride,
                         eval_stride=args.eval_stride, device=args.device, threads=args.threads,
                         overrides=tuple(args.overrides), test_data=tuple(args.test_data), bootstrap=args.bootstrap,
                         ci_seed=args.ci_seed, ensemble=args.ensemble, command=command)


def run(args: argparse.Namespace) -> int:
    report = run_benchmark(spec_from_args(args))
    print(report["text"], file=sys.stdout)
    return 0
