"""Data-layer benchmark: prepare (raw rows/s) and batch assembly (samples/s on one core).

    .venv/bin/python benchmarks/bench_data.py [--rows 1500000] [--batch 128] [--out bench_data.json]

A synthetic 15-minute, 5-lane recording (US-101-like density, lane changes, speed changes) is made
in code (``trajpool.data.synthetic.synthetic_table``). "prepare" is timed twice: the store stage
alone (track table → dataset folder) and, when the NGSIM text reader and cleaning exist, the whole
``prepare`` from an NGSIM text file. Assembly
is timed with ``torch.set_num_threads(1)`` for grid/cartesian, distance/polar and distance/polar_vr.
Targets (issue 2, this 2-core machine): prepare ≥ 200,000 rows/s (brief: 500,000), assembly
≥ 50,000 samples/s (brief: 100,000).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from trajpool.constants import FT
from trajpool.data.batch import BatchAssembler, FeatureConfig
from trajpool.data.build import PrepareConfig
from trajpool.data.dataset import open_dataset
from trajpool.data.prepare import write_dataset
from trajpool.data.synthetic import synthetic_table
from trajpool.data.tracks import TrackTable


def _ngsim_columns(table: TrackTable) -> dict[str, np.ndarray]:
    n = len(table)
    z = np.zeros(n)
    return {"Vehicle_ID": table.vehicle, "Frame_ID": table.frame, "Total_Frames": z + 700,
            "Global_Time": table.frame * 100.0, "Local_X": table.x / FT, "Local_Y": table.y / FT,
            "Global_X": z, "Global_Y": z, "v_Length": table.length / FT, "v_Width": table.width / FT,
            "v_Class": table.vclass, "v_Vel": table.speed / FT, "v_Acc": table.accel / FT, "Lane_ID": table.lane,
            "Preceding": z, "Following": z, "Space_Headway": z, "Time_Headway": z}


class Timer:
    """Wall and CPU (process) seconds: on a shared machine the CPU figure is the stable one."""

    def __enter__(self) -> "Timer":
        self.w, self.c = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc) -> None:
        self.wall, self.cpu = time.perf_counter() - self.w, time.process_time() - self.c


def bench_assembly(ds, fc: FeatureConfig, batch: int, seconds: float = 2.0) -> dict[str, float]:
    """Samples/s over random batches (wall and per CPU-second)."""
    asm = BatchAssembler(ds, fc)
    rng = np.random.default_rng(0)
    idx = rng.permutation(ds.num_samples)
    asm(idx[:batch])  # warm up (page in the memory map)
    n, i = 0, 0
    with Timer() as t:
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            if i + batch > len(idx):
                i = 0
            asm(idx[i:i + batch])
            i += batch
            n += batch
    return {"wall": n / t.wall, "cpu": n / t.cpu}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", type=int, default=1_500_000)
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--seconds", type=float, default=2.0, help="time per assembly measurement")
    p.add_argument("--out", default="bench_data.json")
    p.add_argument("--skip-text", action="store_true", help="skip the NGSIM-text → prepare measurement")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    table = synthetic_table(args.rows)
    results: dict[str, object] = {"rows": len(table), "batch": args.batch,
                                  "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                                              "load_average": list(os.getloadavg())}}
    with tempfile.TemporaryDirectory() as tmp:
        with Timer() as t:
            write_dataset(table, Path(tmp) / "ds", PrepareConfig())
        results["store_seconds"] = {"wall": t.wall, "cpu": t.cpu}
        results["store_rows_per_s"] = {"wall": len(table) / t.wall, "cpu": len(table) / t.cpu}
        ds = open_dataset(Path(tmp) / "ds")
        results["samples"] = ds.num_samples
        results["neighbours_per_sample"] = ds.summary()["neighbours_per_sample"]
        if not args.skip_text:
            try:
                from trajpool.data.cleaning import clean  # noqa: F401
                from trajpool.data.prepare import prepare
                from trajpool.data.readers import read_tracks  # noqa: F401
                from trajpool.data.writers import write_ngsim_text
            except ImportError as exc:
                results["prepare_text"] = f"skipped: {exc}"
            else:
                path = Path(tmp) / "trajectories-0750am-0805am.txt"
                write_ngsim_text(path, _ngsim_columns(table))
                with Timer() as t:
                    prepare([path], Path(tmp) / "ds2")
                results["prepare_text_seconds"] = {"wall": t.wall, "cpu": t.cpu}
                results["prepare_text_rows_per_s"] = {"wall": len(table) / t.wall, "cpu": len(table) / t.cpu}
        assembly = {}
        for fc in (FeatureConfig("cartesian", "grid"), FeatureConfig("polar", "distance"),
                   FeatureConfig("polar_vr", "distance")):
            assembly[f"{fc.neighbourhood}/{fc.representation}"] = bench_assembly(ds, fc, args.batch, args.seconds)
        results["assembly_samples_per_s"] = assembly
        del ds
    Path(args.out).write_text(json.dumps(results, indent=2) + "\n")
    print(f"rows {results['rows']:,}  samples {results['samples']:,}  "
          f"neighbours/sample {results['neighbours_per_sample']}")
    print(f"{'':<40} {'wall':>12} {'per CPU-s':>12}")

    def line(name: str, key: str, unit: str) -> None:
        v = results[key]
        print(f"{name:<40} {v['wall']:>12,.0f} {v['cpu']:>12,.0f}  {unit}")

    line("store stage (table → dataset)", "store_rows_per_s", "rows/s")
    if "prepare_text_seconds" in results:
        line("prepare (NGSIM text → dataset)", "prepare_text_rows_per_s", "rows/s")
        print(f"{'  seconds for the recording':<40} {results['prepare_text_seconds']['wall']:>12.2f} "
              f"{results['prepare_text_seconds']['cpu']:>12.2f}")
    elif "prepare_text" in results:
        print(f"prepare (NGSIM text → dataset): {results['prepare_text']}")
    for name, v in assembly.items():
        print(f"{'assembly ' + name + ' (B=' + str(args.batch) + ', 1 thread)':<40} {v['wall']:>12,.0f} "
              f"{v['cpu']:>12,.0f}  samples/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
