"""The fused LSTM kernel against the Python recurrence (models/lstm.py), interleaved in one process.

    .venv/bin/python benchmarks/bench_lstm.py [--rounds 7] [--steps 8] [--batch 128] [--threads 2]

On a shared or throttled machine two runs minutes apart differ by more than the effect measured, so
each round times ``--steps`` training steps (forward + NLL + maneuver CE + backward + Adam, on
pre-built synthetic batches as ``bench_models.py``) with the kernel, then the same with the Python
recurrence, alternating which goes first; the table gives the median samples/s of each and the
median (min–max) of the per-round ratio. Also the recurrence alone at the encoder's size (H 64,
16 steps, ~1,300 sequences) and the decoder's (H 128, 25 steps of a constant input, batch), forward +
backward. Prints Markdown; ``--json FILE`` also writes the figures.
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


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=7)
    p.add_argument("--steps", type=int, default=8)
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", default=None)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    if L.fused_kernel() is None:
        raise SystemExit("no fused kernel on this machine (no compiler, or TRAJPOOL_FUSED_LSTM=0)")
    rows: dict[str, Any] = {}
    for label, step in (("recurrence encoder (H 64, 16 steps, 1,300 seq)", recurrence_step(64, 1300, 16, False)),
                        ("recurrence decoder (H 128, 25 steps, 128 seq)", recurrence_step(128, 128, 25, True))):
        rows[label] = interleaved(step, a.rounds, a.steps)
    for name in MODELS.names():
        if name in ("cv", "cv_raw"):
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
