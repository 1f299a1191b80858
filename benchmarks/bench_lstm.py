"""The fused LSTM kernel against the Python recurrence (models/lstm.py), interleaved in one process.

    .venv/bin/python benchmarks/bench_lstm.py [--rounds 7] [--steps 8] [--batch 128] [--threads 2]

On a shared or throttled machine two runs minutes apart differ by more than the effect measured, so
each round times ``--steps`` training steps (forward + NLL + maneuver CE + backward + Adam, on
pre-built synthetic batches as ``bench_models.py``) with the kernel, then the same with the Python
recurrence, alternating which goes first; the table gives the median samples/s of each and the
median (min–max) of the per-round ratio. Also the recurrence alone at the encoder's size (H 64,
16 steps, ~1,300 sequences) and the decoder's (H 128, 25 steps of a constant input, batch), forward +
backward. And the roofline of these shapes (``--gemm``): GFLOP/s of one float32 matmul of each
shape the LSTMs multiply, against a 4096² one, for what fraction of the machine's peak a step made
of such products can reach at all. Prints Markdown; ``--json FILE`` also writes the figures.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from typing import Any, Callable

import torch

from bench_models import MAX_NEIGHBOURS, _model  # the same models and batches as bench_models.py
from trajpool.data.synthetic import random_batch
from trajpool.models import MODELS
from trajpool.models import lstm as L
from trajpool.models.losses import maneuver_loss, nll_loss
from trajpool.models.zoo import PHYSICS_BASELINES


def train_step(name: str, batch_size: int) -> Callable[[int], None]:
    model = _model(name, maneuvers=True)
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    batches = [random_batch(batch_size, model.representation, model.neighbourhood, MAX_NEIGHBOURS, seed=s)
               for s in range(3)]

    def step(i: int) -> None:
        b = batches[i % len(batches)]
        pred = model(b, modes="true")
        loss = nll_loss(pred, b) + maneuver_loss(pred, b)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return step


def recurrence_step(hidden: int, n: int, steps: int, constant: bool) -> Callable[[int], None]:
    gx = torch.randn(4 * hidden, n) if constant else torch.randn(steps, 4 * hidden, n)
    w = torch.randn(4 * hidden, hidden) * 0.2
    grad = torch.randn(steps, hidden, n)

    def step(i: int) -> None:
        a, b = gx.clone().requires_grad_(), w.clone().requires_grad_()
        L._Recurrence.apply(a, b, steps).backward(grad)
    return step


def interleaved(step: Callable[[int], None], rounds: int, steps: int) -> dict[str, Any]:
    """Seconds per step with the kernel and with the Python path, ``rounds`` alternating rounds."""
    fused_use, python_use = L._use_fused, (lambda gx: None)
    times: dict[str, list[float]] = {"fused": [], "python": []}
    for use in (fused_use, python_use):  # warm-up, both paths
        L._use_fused = use
        for i in range(3):
            step(i)
    try:
        for r in range(rounds):
            order = ("fused", "python") if r % 2 == 0 else ("python", "fused")
            for which in order:
                L._use_fused = fused_use if which == "fused" else python_use
                t0 = time.perf_counter()
                for i in range(steps):
                    step(i)
                times[which].append((time.perf_counter() - t0) / steps)
    finally:
        L._use_fused = fused_use
    ratio = [p / f for f, p in zip(times["fused"], times["python"])]
    return {"fused_s": statistics.median(times["fused"]), "python_s": statistics.median(times["python"]),
            "speedup": statistics.median(ratio), "speedup_min": min(ratio), "speedup_max": max(ratio),
            "rounds": rounds}


GEMM_SHAPES = (  # (what, M, K, N): an (M×K) @ (K×N) product of a training step at batch 128
    ("4096² (the peak of run.py)", 4096, 4096, 4096),
    ("encoder recurrence W_hh·h (H 64, ~1,300 seq)", 256, 64, 1300),
    ("encoder input projection (16 steps × 1,300 seq, 32 → 4·64)", 20800, 32, 256),
    ("encoder weight gradient Σ_t δ·hᵀ (4·64 × 1,300 × 64)", 256, 1300, 64),
    ("decoder recurrence W_hh·h (H 128, 128 seq)", 512, 128, 128),
    ("decoder weight gradient (4·128 × 128 × 128)", 512, 128, 128),
    ("decoder output layer (25 steps × 128, 128 → 5)", 3200, 128, 5),
)


def gemm_rates(seconds: float = 0.5, repeats: int = 5) -> dict[str, Any]:
    """Median (min–max) GFLOP/s of ``repeats`` timings of each GEMM_SHAPES product (out= preallocated)."""
    rows: dict[str, Any] = {}
    for what, m, k, n in GEMM_SHAPES:
        a, b, out = torch.randn(m, k), torch.randn(k, n), torch.empty(m, n)
        for _ in range(3):
            torch.mm(a, b, out=out)
        reps = max(1, int(seconds / max(_time_mm(a, b, out, 1), 1e-7)))
        rates = [2 * m * k * n / _time_mm(a, b, out, reps) / 1e9 for _ in range(repeats)]
        rows[what] = {"shape": [m, k, n], "gflops": statistics.median(rates), "min": min(rates), "max": max(rates)}
    return rows


def _time_mm(a: torch.Tensor, b: torch.Tensor, out: torch.Tensor, reps: int) -> float:
    t0 = time.perf_counter()
    for _ in range(reps):
        torch.mm(a, b, out=out)
    return (time.perf_counter() - t0) / reps


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=7)
    p.add_argument("--steps", type=int, default=8)
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", default=None)
    p.add_argument("--gemm", action="store_true", help="only the GEMM roofline of the LSTMs' shapes")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    if a.gemm:
        gemm = gemm_rates()
        peak = gemm[GEMM_SHAPES[0][0]]["gflops"]
        print(f"| product ({a.threads} threads) | M × K × N | GFLOP/s, median (min–max) | of the 4096² rate |")
        print("|---|---|---|---|")
        for what, r in gemm.items():
            shape = " × ".join(map(str, r["shape"]))
            rate = f"{r['gflops']:.1f} ({r['min']:.1f}–{r['max']:.1f})"
            print(f"| {what} | {shape} | {rate} | {r['gflops'] / peak:.0%} |")
        if a.json:
            with open(a.json, "w") as f:
                json.dump({"threads": a.threads, "gemm": gemm}, f, indent=2)
        return
    if L.fused_kernel() is None:
        raise SystemExit("no fused kernel on this machine (no compiler, or TRAJPOOL_FUSED_LSTM=0)")
    rows: dict[str, Any] = {}
    for label, step in (("recurrence encoder (H 64, 16 steps, 1,300 seq)", recurrence_step(64, 1300, 16, False)),
                        ("recurrence decoder (H 128, 25 steps, 128 seq)", recurrence_step(128, 128, 25, True))):
        rows[label] = interleaved(step, a.rounds, a.steps)
    for name in MODELS.names():
        if name in PHYSICS_BASELINES:
            continue
        rows[f"train step {name} @{a.batch}"] = r = interleaved(train_step(name, a.batch), a.rounds, a.steps)
        r["fused_samples_s"], r["python_samples_s"] = a.batch / r["fused_s"], a.batch / r["python_s"]
    print(f"| what | fused | Python | speed-up, median (min–max) of {a.rounds} rounds |")
    print("|---|---:|---:|---|")
    def unit(label: str, s: float) -> str:
        return f"{a.batch / s:,.0f} samples/s" if label.startswith("train") else f"{s * 1e3:.2f} ms"

    for label, r in rows.items():
        print(f"| {label} | {unit(label, r['fused_s'])} | {unit(label, r['python_s'])} | "
              f"{r['speedup']:.2f}× ({r['speedup_min']:.2f}–{r['speedup_max']:.2f}) |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"threads": a.threads, "batch": a.batch, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
