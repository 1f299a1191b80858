"""TensorBoard scalars of a run: the numbers of its metrics.jsonl records, written into ``RUN/tensorboard/``
when the optional ``tensorboard`` package is installed (``pip install 'trajpool[tensorboard]'``), so that
``tensorboard --logdir runs/`` shows every run's curves. metrics.jsonl stays the record; without the
package nothing is written. Only the main process writes (``train/loop.py`` opens it there).

Tags: ``train/loss`` and ``train/samples_per_s`` (every ``log_every`` steps), ``val/loss``,
``val/rmse_<k>s`` and ``val/nll_<k>s`` (k = 1…5, every validation), ``epoch/train_loss`` and
``epoch/train_samples_per_s``; the x axis is the optimizer step.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)


class Scalars:
    """A TensorBoard writer of metrics records, or nothing (``Scalars()``: no tensorboard, not the main process)."""

    def __init__(self, writer: Any = None) -> None:
        self._writer = writer

    @classmethod
    def open(cls, folder: Path, purge_step: int = 0) -> Scalars:
        """A writer into ``folder``; events at ``purge_step`` and after, from an earlier attempt of the run
        (steps redone after a resume, or a fresh run's stale folder at 0), are hidden by TensorBoard."""
        try:  # the optional tensorboard package (torch's writer needs it)
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            log.debug("no TensorBoard scalars: the tensorboard package is not installed")
            return cls()
        return cls(SummaryWriter(str(folder), purge_step=purge_step))

    @property
    def enabled(self) -> bool:
        return self._writer is not None

    def add(self, record: dict[str, Any]) -> None:
        """The numbers of one metrics.jsonl record at its step (non-finite ones, written as null, skipped)."""
        if self._writer is None or "step" not in record:
            return
        for tag, value in scalars_of(record).items():
            self._writer.add_scalar(tag, value, record["step"])

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def scalars_of(record: dict[str, Any]) -> dict[str, float]:
    """{tag: value} of a metrics.jsonl record ("step" or "epoch"; a "stop" line has none)."""
    out: dict[str, Any] = {}
    if record.get("event") == "step":
        out = {"train/loss": record.get("loss"), "train/samples_per_s": record.get("samples_per_s")}
    elif record.get("event") == "epoch":
        out = {"val/loss": record.get("val_loss"), "epoch/train_loss": record.get("train_loss"),
               "epoch/train_samples_per_s": record.get("train_samples_per_s")}
        for name in ("rmse", "nll"):
            for k, v in enumerate(record.get(f"val_{name}") or [], start=1):
                out[f"val/{name}_{k}s"] = v
    return {tag: float(v) for tag, v in out.items() if isinstance(v, (int, float)) and math.isfinite(v)}
