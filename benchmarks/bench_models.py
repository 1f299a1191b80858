"""Model speed on CPU: training steps/s and 9-mode inference latency for every registered model.

    .venv/bin/python benchmarks/bench_models.py --out benchmarks/results [--threads 2] [--quick]

Training step = forward (modes="true") + masked NLL (+ maneuver CE) + backward + Adam step, on
pre-built synthetic batches (``trajpool.data.synthetic.random_batch``, up to 12 neighbours, ~75 %
real, i.e. ~9 per sample, like dense NGSIM traffic). Inference = ``model(batch, modes="all")`` under
``torch.inference_mode``. Writes ``bench_models.json`` and ``bench_models.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import torch

from trajpool.data.synthetic import random_batch
from trajpool.formatting import fmt
from trajpool.models import MODELS, create_model
from trajpool.models.losses import maneuver_loss, nll_loss
from trajpool.models.normalization import feature_stats
from trajpool.runtime import configure_cpu

MAX_NEIGHBOURS = 12


def _model(name: str, maneuvers: bool | None) -> torch.nn.Module:
    model = create_model(name, maneuvers=maneuvers) if name != "cv" else create_model(name)
    if name != "cv":
        model.set_normalization(*feature_stats(random_batch(256, model.representation, model.neighbourhood,
                                                            MAX_NEIGHBOURS, seed=1)))
    return model


def train_rate(name: str, batch_size: int, steps: int, maneuvers: bool | None) -> tuple[float, float]:
    """samples/s of forward + loss + backward + Adam step (best of ``steps`` timed steps: on a shared
    machine the best step is the one least disturbed by other processes), and the same from process
    CPU time (all threads together), which other processes disturb less."""
    model = _model(name, maneuvers)
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    batches = [random_batch(batch_size, model.representation, model.neighbourhood, MAX_NEIGHBOURS, seed=s)
               for s in range(3)]
    times, cpu = [], []
    for i in range(steps + 2):
        batch = batches[i % len(batches)]
        t0, c0 = time.perf_counter(), time.process_time()
        pred = model(batch, modes="true")
        loss = nll_loss(pred, batch) + maneuver_loss(pred, batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        if i >= 2:  # warm-up
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
    return batch_size / min(times), batch_size / min(cpu)


def infer_ms(name: str, agents: int, repeats: int, maneuvers: bool | None) -> tuple[float, float]:
    """Best-of-``repeats`` milliseconds of one 9-mode (modes="all") forward for ``agents`` samples."""
    model = _model(name, maneuvers).eval()
    batch = random_batch(agents, model.representation, model.neighbourhood, MAX_NEIGHBOURS, seed=3)
    times, cpu = [], []
    with torch.inference_mode():
        for i in range(repeats + 2):
            t0, c0 = time.perf_counter(), time.process_time()
            model(batch, modes="all")
            if i >= 2:
                times.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
    return 1000.0 * min(times), 1000.0 * min(cpu)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-flush-denormal", action="store_true")
    ap.add_argument("--no-keep-memory", action="store_true", help="leave glibc's malloc thresholds as they are")
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    ap.add_argument("--models", nargs="*", default=None)
    args = ap.parse_args()
    configure_cpu(num_threads=args.threads, flush_denormal=not args.no_flush_denormal,
                  keep_memory=not args.no_keep_memory)
    steps, repeats = (5, 5) if args.quick else (20, 20)
    rows = []
    for name in args.models or MODELS.names():
        row: dict[str, object] = {"name": name}
        # maneuvers=True is what the 9-mode inference is about; training uses the model's default
        if MODELS.get(name)().trainable:
            row["train_128"], row["train_128_cpu"] = train_rate(name, 128, steps, None)
            row["train_1024"], row["train_1024_cpu"] = train_rate(name, 1024, max(3, steps // 4), None)
        mnv = True if name != "cv" else None
        for agents in (1, 64, 1024):
            reps = repeats if agents < 1024 else max(3, repeats // 4)
            row[f"infer9_{agents}_ms"], row[f"infer9_{agents}_cpu_ms"] = infer_ms(name, agents, reps, mnv)
        rows.append(row)
        print(json.dumps(row))
    meta = {"load_average_1min": os.getloadavg()[0], "torch": torch.__version__, "threads": args.threads,
            "flush_denormal": not args.no_flush_denormal,
            "keep_memory": not args.no_keep_memory, "machine": platform.processor() or platform.machine(),
            "max_neighbours": MAX_NEIGHBOURS}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_models.json").write_text(json.dumps({"meta": meta, "results": rows}, indent=2) + "\n")
    lines = ["| model | train samples/s @128 (wall) | @128 (CPU time) | @1024 (wall) | @1024 (CPU time) | "
             "9 modes, 1 agent (ms) | 9 modes, 64 agents (ms) | 64 agents (CPU ms) | 9 modes, 1024 agents (ms) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        def cell(key: str, digits: int = 0, r: dict = r) -> str:
            return fmt(r.get(key), digits)
        lines.append(f"| {r['name']} | {cell('train_128')} | {cell('train_128_cpu')} | {cell('train_1024')} | "
                     f"{cell('train_1024_cpu')} | {cell('infer9_1_ms', 2)} | "
                     f"{cell('infer9_64_ms', 2)} | {cell('infer9_64_cpu_ms', 2)} | {cell('infer9_1024_ms', 1)} |")
    (args.out / "bench_models.md").write_text(
        f"torch {meta['torch']}, {args.threads} threads, flush_denormal={meta['flush_denormal']}, "
        f"best of repeated runs, load average at the end {meta['load_average_1min']:.1f}\n\n"
        + "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
