"""Evaluation throughput (issue 16 §2): test samples per second for the full metric set.

    .venv/bin/python benchmarks/bench_eval.py --out benchmarks/results [--data DS] [--samples 20000]
        [--models polar_vr,csp] [--repeats 3] [--profile]

``trajpool.evaluate.evaluate_model`` as ``trajpool evaluate`` and the benchmark run it: 9 modes, RMSE,
NLL, ADE/FDE, minADE/minFDE, the maneuver metrics, the per-sample errors and 1000 bootstrap
resamples of the vehicle intervals. ``--data``: a prepared dataset (its test split, every
``stride``-th keep sample so that about ``--samples`` remain); without it a synthetic dataset is
built. Models are untrained (the compute is that of a trained one). Writes ``bench_eval.json`` and
``bench_eval.md``; ``--profile`` prints the top functions by cumulative time of one pass.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import time

import numpy as np
import torch

from trajpool.data.batch import BatchAssembler
from trajpool.data.build import PrepareConfig
from trajpool.data.dataset import Dataset, open_dataset
from trajpool.data.synthetic import synthetic_table
from trajpool.evaluate.evaluate import evaluate_model
from trajpool.features import feature_config_for
from trajpool.models import create_model
from trajpool.models.normalization import feature_stats


def dataset(path: str | None) -> Dataset:
    if path:
        return open_dataset(path)
    return Dataset.from_tracks(synthetic_table(300_000, seed=0), PrepareConfig(split="random_vehicle"))


def model_for(name: str, ds: Dataset) -> torch.nn.Module:
    model = create_model(name, maneuvers=True)
    sample = ds.split_indices("train")[:2048]
    model.set_normalization(*feature_stats(BatchAssembler(ds, feature_config_for(model))(sample)))
    return model.eval()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="benchmarks/results")
    parser.add_argument("--data", default=None)
    parser.add_argument("--samples", type=int, default=20000)
    parser.add_argument("--models", default="polar_vr,csp")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--bootstrap", type=int, default=1000)
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args(argv)
    from run import machine, write_results  # benchmarks/run.py (this script's folder is on sys.path when run as a file)

    torch.manual_seed(0)
    ds = dataset(args.data)
    keep = int(np.sum(np.asarray(ds.samples["cls"])[ds.split_indices("test")] == 0))
    stride = max(1, keep // max(args.samples, 1))
    rows, report = [], {"machine": machine(), "threads": torch.get_num_threads(), "stride": stride, "models": {}}
    for name in args.models.split(","):
        model = model_for(name, ds)
        rates, n = [], 0
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            res = evaluate_model(model, ds, "test", stride=stride, bootstrap=args.bootstrap)
            n = res["subsets"]["overall"]["n"]
            rates.append(n / (time.perf_counter() - t0))
        report["models"][name] = {"samples": n, "samples_per_s": rates}
        rows.append(f"| {name} | {n:,} | {statistics.median(rates):,.0f} ({min(rates):,.0f}–{max(rates):,.0f}) |")
        if args.profile:
            prof = cProfile.Profile()
            prof.enable()
            evaluate_model(model, ds, "test", stride=stride, bootstrap=args.bootstrap)
            prof.disable()
            pstats.Stats(prof).sort_stats("cumulative").print_stats(25)
    lines = ["# Evaluation throughput (9 modes, full metric set, "
             f"{args.bootstrap} bootstrap resamples, {report['threads']} threads)", "",
             "| model | samples | samples/s median (min–max) |", "|---|---:|---|", *rows]
    write_results(args.out, "bench_eval", report, lines)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
