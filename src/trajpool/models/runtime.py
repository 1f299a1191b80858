"""CPU runtime settings the trainer and the benchmarks call once at start-up."""

from __future__ import annotations

import torch


def configure_cpu(num_threads: int | None = None, flush_denormal: bool = True) -> None:
    """Flush denormal floats to zero (LSTM backward on CPU otherwise hits slow denormal arithmetic,
    a large hidden cost in the reference code) and optionally set the intra-op thread count."""
    if flush_denormal:
        torch.set_flush_denormal(True)
    if num_threads is not None:
        torch.set_num_threads(num_threads)
