"""Memory benchmark: peak resident memory of ``prepare`` and of one training epoch on a large dataset.

    .venv/bin/python benchmarks/bench_memory.py [--rows 6000000] [--work DIR] [--stride 100]
                                                [--out bench_memory.json] [--keep]

1. A synthetic NGSIM text file of ``--rows`` rows (US-101-like density: the generator of
   ``bench_data.py`` with the recording lengthened in proportion, so the neighbour counts stay
   realistic) is written with ``write_ngsim_text`` (the whole NGSIM release is ~6 M rows in 6 files).
2. ``prepare`` runs in a fresh process; 3. one training epoch (vlstm, batch 128, the MSE phase, every
   ``--stride``-th frame of the training split, then the validation pass) runs in another, on the
   memory-mapped dataset that step 2 wrote.

Each child process reports VmHWM (peak resident set, what ``getrusage`` calls maxrss) and, sampled
every 20 ms, the peaks of RssAnon (private memory: what a dataset larger than RAM would exhaust) and
RssFile (pages of memory-mapped files: the kernel drops them under pressure). Writes JSON, prints a
table. Every figure is for the machine it ran on (``platform`` in the JSON).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent


# ---- measuring a process from the inside ----------------------------------------------------------------

def _status_kib(keys: tuple[str, ...]) -> dict[str, int]:
    out = {}
    with open("/proc/self/status") as f:
        for line in f:
            name, _, rest = line.partition(":")
            if name in keys:
                out[name] = int(rest.split()[0])
    return out


class PeakSampler:
    """Peaks of RssAnon / RssFile sampled every ``interval`` s in a thread; VmHWM read at the end."""

    def __init__(self, interval: float = 0.02) -> None:
        self.interval, self.peak = interval, {"RssAnon": 0, "RssFile": 0}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            s = _status_kib(("RssAnon", "RssFile"))
            for k, v in s.items():
                self.peak[k] = max(self.peak[k], v)
            self._stop.wait(self.interval)

    def __enter__(self) -> "PeakSampler":
        self.t0 = time.perf_counter()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.wall = time.perf_counter() - self.t0
        self.hwm = _status_kib(("VmHWM",))["VmHWM"]

    def result(self) -> dict[str, float]:
        mib = 1024.0
        return {"wall_s": self.wall, "vm_hwm_mib": self.hwm / mib, "peak_rss_anon_mib": self.peak["RssAnon"] / mib,
                "peak_rss_file_mib": self.peak["RssFile"] / mib}


def _dir_mib(path: Path) -> float:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) / 2**20


# ---- the phases (each run in its own process) ---------------------------------------------------------

def phase_generate(rows: int, path: Path) -> dict[str, Any]:
    sys.path.insert(0, str(HERE))
    from bench_data import _ngsim_columns
    from trajpool.data.synthetic import synthetic_table
    from trajpool.data.writers import write_ngsim_text

    with PeakSampler() as m:
        # bench_data's density: 1.5 M rows in 9000 frames (15 min); keep it by lengthening the recording
        table = synthetic_table(rows, seed=0, n_frames=max(9000, int(9000 * rows / 1_500_000)))
        write_ngsim_text(path, _ngsim_columns(table))
    return {"rows": len(table), "file_mib": path.stat().st_size / 2**20, **m.result()}


def phase_prepare(path: Path, out: Path) -> dict[str, Any]:
    from trajpool.data.dataset import open_dataset
    from trajpool.data.prepare import prepare

    with PeakSampler() as m:
        prepare([path], out, location="us101")
    ds = open_dataset(out)
    return {"samples": ds.num_samples, "rows": int(ds.meta.get("counts", {}).get("rows", 0) or 0),
            "dataset_mib": _dir_mib(out), "input_mib": path.stat().st_size / 2**20, **m.result()}


def phase_train(data: Path, run: Path, stride: int) -> dict[str, Any]:
    import torch

    from trajpool.data.dataset import open_dataset
    from trajpool.train import TrainConfig, train

    torch.set_num_threads(max(1, (os.cpu_count() or 2) // 2))
    cfg = TrainConfig(data=str(data), model="vlstm", out=str(run), batch_size=128, mse_epochs=1, nll_epochs=0,
                      stride=stride, val_stride=stride * 4, log_every=0, prefetch=True,
                      model_args={"enc_dim": 32, "dec_dim": 64})
    with PeakSampler() as m:
        train(cfg)
    ds = open_dataset(data)
    summary = json.loads((run / "summary.json").read_text())
    return {"train_samples": summary.get("train_samples"), "steps": summary.get("steps"),
            "dataset_samples": ds.num_samples, "dataset_mib": _dir_mib(data), "stride": stride, **m.result()}


def _child(args: list[str]) -> dict[str, Any]:
    """Run one phase in a fresh interpreter (its peak memory is its own)."""
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--phase", *args],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"phase {args[0]} failed:\n{proc.stderr[-4000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", type=int, default=6_000_000, help="rows of the synthetic NGSIM file (default 6 M)")
    p.add_argument("--work", default=None, help="folder for the file, dataset and run (default: a temp folder)")
    p.add_argument("--stride", type=int, default=100, help="training samples: every K-th frame (one epoch)")
    p.add_argument("--out", default="bench_memory.json")
    p.add_argument("--keep", action="store_true", help="keep the generated file, dataset and run")
    p.add_argument("--phase", nargs="+", help=argparse.SUPPRESS)  # internal: run one phase, print JSON
    args = p.parse_args(argv)
    if args.phase:
        name, rest = args.phase[0], args.phase[1:]
        if name == "generate":
            res = phase_generate(int(rest[0]), Path(rest[1]))
        elif name == "prepare":
            res = phase_prepare(Path(rest[0]), Path(rest[1]))
        else:
            res = phase_train(Path(rest[0]), Path(rest[1]), int(rest[2]))
        print(json.dumps(res))
        return 0

    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="trajpool-bench-memory-"))
    work.mkdir(parents=True, exist_ok=True)
    text, ds, run = work / "synthetic-us101.txt", work / "dataset", work / "run"
    shutil.rmtree(ds, ignore_errors=True)
    shutil.rmtree(run, ignore_errors=True)
    results: dict[str, Any] = {"rows": args.rows, "platform": {"machine": platform.machine(),
                                                               "cpus": os.cpu_count(),
                                                               "python": platform.python_version()}}
    try:
        with open("/proc/meminfo") as f:
            results["platform"]["mem_total_mib"] = int(f.readline().split()[1]) / 1024
        results["generate"] = _child(["generate", str(args.rows), str(text)])
        results["prepare"] = _child(["prepare", str(text), str(ds)])
        results["train_epoch"] = _child(["train", str(ds), str(run), str(args.stride)])
    finally:
        if not args.keep and not args.work:
            shutil.rmtree(work, ignore_errors=True)
    Path(args.out).write_text(json.dumps(results, indent=2) + "\n")
    g, pr, tr = results["generate"], results["prepare"], results["train_epoch"]
    print(f"{'phase':<12} {'wall s':>8} {'VmHWM MiB':>10} {'RssAnon MiB':>12} {'RssFile MiB':>12}  what")
    for name, r, what in (
            ("generate", g, f"{g['rows']:,} rows → {g['file_mib']:.0f} MiB NGSIM text"),
            ("prepare", pr, f"{pr['input_mib']:.0f} MiB text → {pr['samples']:,} samples, {pr['dataset_mib']:.0f} MiB "
                            "dataset"),
            ("train epoch", tr, f"{tr['steps']} steps ({tr['train_samples']:,} samples, stride {tr['stride']}) "
                                f"on the {tr['dataset_mib']:.0f} MiB memory-mapped dataset")):
        print(f"{name:<12} {r['wall_s']:>8.1f} {r['vm_hwm_mib']:>10.0f} {r['peak_rss_anon_mib']:>12.0f} "
              f"{r['peak_rss_file_mib']:>12.0f}  {what}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
