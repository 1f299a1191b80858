"""GPU benchmark, one run: the training step per model at batch 128/1024/4096 with and without AMP,
and one training epoch over a full-NGSIM-size dataset. Writes JSON (+ a Markdown table).

    .venv/bin/python benchmarks/gpu.py [--device cuda] [--out benchmarks/results/gpu] [--data DATASET]
                                       [--work DIR] [--epoch-model csp] [--quick]
    .venv/bin/python benchmarks/gpu.py --device cpu --quick      # checks the logic without a GPU

Step ("whole step", as ``trajpool.train`` runs it): batch assembly on the CPU in the loop's
prefetch thread → pinned memory → non-blocking copy → forward (+ bfloat16 autocast with AMP) →
NLL + maneuver loss → backward → clipping → Adam; timed between ``torch.cuda.synchronize`` calls.
"Device only" is the same on batches already on the GPU (what the model alone sustains); the data
wait is the share of the whole step spent blocked on the next batch.

Dataset: ``--data`` (a prepared dataset folder), else one built here of six 15-minute recordings
(``trajpool.data.synthetic.synthetic_table``, 1.5 M rows each, NGSIM-like density; ``--quick``: two of 200 k rows)
written with ``data.prepare.write_dataset``. The epoch is ``trajpool.train.train`` with one MSE epoch
at ``--epoch-batch`` (default 1024), prefetch on, AMP on, validation on every 50th val frame.
Goal (issue 7): ≤ 60 s per epoch on one H100.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402
import torch  # noqa: E402

log = logging.getLogger("benchmarks.gpu")
MODELS = ("slstm", "csp", "sgan", "polar", "polar_vr", "vlstm")
RECORDING_ROWS = 1_500_000


def device_info(device: torch.device) -> dict[str, Any]:
    info: dict[str, Any] = {"device": str(device), "torch": torch.__version__, "python": platform.python_version(),
                            "cpu_cores": os.cpu_count(), "platform": platform.platform()}
    if device.type == "cuda":
        p = torch.cuda.get_device_properties(device)
        info.update(name=p.name, capability=f"{p.major}.{p.minor}", memory_gib=round(p.total_memory / 2**30, 1),
                    cuda=torch.version.cuda, cudnn=torch.backends.cudnn.version())
    return info


def build_dataset(work: Path, recordings: int, rows: int) -> Path:
    """``recordings`` synthetic 15-minute recordings in one dataset (made once, reused)."""
    from trajpool.data.build import PrepareConfig
    from trajpool.data.prepare import write_dataset
    from trajpool.data.synthetic import synthetic_table
    from trajpool.data.tracks import RecordingInfo, TrackTable

    out = work / f"dataset-{recordings}x{rows}"
    if (out / "meta.json").exists():
        return out
    tables = [synthetic_table(rows, seed=s, n_frames=max(1500, round(9000 * rows / RECORDING_ROWS)))
              for s in range(recordings)]
    cols = {name: np.concatenate([getattr(t, name) for t in tables])
            for name in ("vehicle", "frame", "x", "y", "speed", "accel", "lane", "length", "width", "vclass")}
    rec = np.concatenate([np.full(len(t), i, np.int32) for i, t in enumerate(tables)])
    infos = [RecordingInfo(name=f"synthetic-{i}", source="synthetic", location="us101",
                           lane_roles=dict(tables[0].recordings[0].lane_roles)) for i in range(recordings)]
    write_dataset(TrackTable(recording=rec, recordings=infos, **cols), out, PrepareConfig())
    return out


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def step_rates(name: str, ds, device: torch.device, batch_size: int, amp: bool, steps: int,
               repeats: int) -> dict[str, Any]:
    """Whole-step and device-only samples/s (median, min, max of ``repeats`` runs of ``steps``)."""
    from run import _setup, batch_indices, spread, training_step
    from trajpool.train.loop import prefetched

    model, asm, idx = _setup(name, ds)
    model.to(device).train()
    one = training_step(model, torch.optim.Adam(model.parameters(), lr=1e-3), device.type, amp)
    chunk = batch_indices(np.random.default_rng(1).permutation(idx), batch_size)
    cuda = device.type == "cuda"

    def load(indices):
        b = asm(indices)
        return b.pin_memory() if cuda else b

    def whole(start: int) -> tuple[float, float]:
        it = iter(prefetched(load, (chunk(s) for s in range(start, start + steps)), True))
        wait = 0.0
        _sync(device)
        t0 = time.perf_counter()
        for _ in range(steps):
            t = time.perf_counter()
            batch = next(it)
            wait += time.perf_counter() - t
            one(batch.to(device, non_blocking=True))
        _sync(device)
        return time.perf_counter() - t0, wait

    resident = [asm(chunk(s)).to(device) for s in range(3)]

    def device_only() -> float:
        _sync(device)
        t0 = time.perf_counter()
        for s in range(steps):
            one(resident[s % 3])
        _sync(device)
        return time.perf_counter() - t0

    for b in resident[:2]:  # warm-up (cuDNN/oneDNN plans, allocator)
        one(b)
    whole(0)
    runs = [whole(1 + r * steps) for r in range(repeats)]
    dev = [device_only() for _ in range(repeats)]
    n = steps * batch_size
    out = {"whole_samples_per_s": spread([n / w for w, _ in runs]),
           "data_wait_fraction": spread([wt / w for w, wt in runs]),
           "device_only_samples_per_s": spread([n / d for d in dev])}
    if cuda:
        out["max_memory_gib"] = torch.cuda.max_memory_allocated(device) / 2**30
        torch.cuda.reset_peak_memory_stats(device)
    return out


def epoch_time(data: Path, work: Path, model: str, device: torch.device, batch: int, amp: bool,
               quick: bool) -> dict[str, Any]:
    """One MSE epoch of ``trajpool.train.train`` over the whole training split (+ a thin validation)."""
    import shutil

    from trajpool.train import TrainConfig, train

    run = work / f"epoch-{model}-{batch}-{'amp' if amp else 'fp32'}"
    shutil.rmtree(run, ignore_errors=True)
    cfg = TrainConfig(data=str(data), model=model, out=str(run), batch_size=batch, mse_epochs=1, nll_epochs=0,
                      device=str(device), amp=amp, prefetch=True, log_every=0, val_stride=50,
                      eval_batch_size=4096, max_steps=20 if quick else None)
    t0 = time.perf_counter()
    train(cfg)
    wall = time.perf_counter() - t0
    s = json.loads((run / "summary.json").read_text())
    return {"model": model, "batch": batch, "amp": amp, "train_samples": s["train_samples"], "steps": s["steps"],
            "epoch_train_s": s.get("epoch_train_s") or s["train_s"], "samples_per_s": s["train_samples_per_s"],
            "wall_s_with_setup_and_validation": wall, "quick": quick}


def markdown(res: dict[str, Any]) -> str:
    d = res["device"]
    lines = [f"# trajpool GPU benchmark — {d.get('name', d['device'])}", "",
             f"torch {d['torch']}, CUDA {d.get('cuda')}, cuDNN {d.get('cudnn')}; dataset {res['dataset']['samples']:,} "
             "samples. samples/s: median (min–max).", "",
             "| model | batch | AMP | whole step | device only | data wait |", "|---|---|---|---|---|---|"]
    for r in res["steps"]:
        w, o, dw = r["whole_samples_per_s"], r["device_only_samples_per_s"], r["data_wait_fraction"]
        lines.append(f"| {r['model']} | {r['batch']} | {'bf16' if r['amp'] else 'fp32'} | {w['median']:,.0f} "
                     f"({w['min']:,.0f}–{w['max']:,.0f}) | {o['median']:,.0f} | {dw['median']:.0%} |")
    for e in res.get("epochs", []):
        lines += ["", f"epoch ({e['model']}, batch {e['batch']}, {'bf16' if e['amp'] else 'fp32'}): "
                      f"{e['epoch_train_s']:.1f} s for {e['train_samples']:,} samples ({e['samples_per_s']:,.0f}/s)"]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda")
    p.add_argument("--quick", action="store_true", help="small dataset, batch 128/1024, few steps (logic check)")
    p.add_argument("--out", type=Path, default=HERE / "results" / "gpu")
    p.add_argument("--work", type=Path, default=Path("/tmp/trajpool-bench-gpu"))
    p.add_argument("--data", type=Path, default=None, help="a prepared dataset (default: built here, 6 recordings)")
    p.add_argument("--models", nargs="+", default=list(MODELS))
    p.add_argument("--batches", nargs="+", type=int, default=None, help="default 128 1024 4096 (quick: 128 1024)")
    p.add_argument("--epoch-model", nargs="*", default=["csp"], help="models timed over one epoch (none: skip)")
    p.add_argument("--epoch-batch", type=int, default=1024)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    logging.getLogger("trajpool").setLevel(logging.WARNING)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("no CUDA device here; use --device cpu --quick to check the logic")
    torch.set_flush_denormal(True)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
    args.work.mkdir(parents=True, exist_ok=True)
    from trajpool.data.dataset import open_dataset

    data = args.data or (build_dataset(args.work, 2, 200_000) if args.quick else
                         build_dataset(args.work, 6, RECORDING_ROWS))
    ds = open_dataset(data)
    res: dict[str, Any] = {"device": device_info(device), "quick": args.quick,
                           "dataset": {"path": str(data), "samples": int(ds.num_samples),
                                       "train_samples": int(len(ds.split_indices("train")))}, "steps": []}
    steps, repeats = (3, 1) if args.quick else (20, 3)
    batches = args.batches or ([128, 1024] if args.quick else [128, 1024, 4096])
    args.out.mkdir(parents=True, exist_ok=True)
    for name in args.models:
        for b in batches:
            for amp in (False, True):
                r = step_rates(name, ds, device, b, amp, steps, repeats)
                res["steps"].append({"model": name, "batch": b, "amp": amp, **r})
                log.info("%s batch %d amp=%s: whole %.0f, device only %.0f samples/s, data wait %.0f%%", name, b,
                         amp, r["whole_samples_per_s"]["median"], r["device_only_samples_per_s"]["median"],
                         100 * r["data_wait_fraction"]["median"])
        (args.out / "gpu.json").write_text(json.dumps(res, indent=2) + "\n")  # partial results survive a timeout
    res["epochs"] = []
    for name in args.epoch_model:
        res["epochs"].append(epoch_time(data, args.work, name, device, args.epoch_batch, device.type == "cuda",
                                        args.quick))
        log.info("epoch %s: %.1f s", name, res["epochs"][-1]["epoch_train_s"])
    (args.out / "gpu.json").write_text(json.dumps(res, indent=2) + "\n")
    (args.out / "gpu.md").write_text(markdown(res))
    log.info("wrote %s", args.out / "gpu.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
