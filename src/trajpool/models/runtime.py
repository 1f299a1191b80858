"""CPU runtime settings the trainer and the benchmarks call once at start-up."""

from __future__ import annotations

import torch


def configure_cpu(num_threads: int | None = None, flush_denormal: bool = True) -> None:
    """Flush denormal floats to zero (LSTM backward on CPU otherwise hits slow denormal arithmetic,
    a large hidden cost in the reference code) and optionally set the intra-op thread count.

    Measured here (benchmarks/bench_models.py, csp, 150 training steps on synthetic data): flushing
    neither helped nor hurt (±2 %), so it stays on as the safe default. On a machine whose cores
    are shared with other busy processes, ``num_threads=1`` was 3–10× faster than 2 threads (the
    OpenMP workers wait for each other); use more threads only on otherwise idle cores."""
    if flush_denormal:
        torch.set_flush_denormal(True)
    if num_threads is not None:
        torch.set_num_threads(num_threads)
