"""Evaluation: metrics (pure functions), a deterministic pass over a split, the paper's tables."""

from trajpool.evaluate.evaluate import evaluate_model

__all__ = ["evaluate_model"]
