"""Where a training run stands (``LoopState``, saved in every checkpoint) and the rules that move it on:
early stopping per phase and the phase change (``end_of_epoch``), which validated checkpoint becomes
``best.pt`` (``take_best``), which phases took steps (``phases_run``). docs/reference.md §6 states them."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from trajpool.train.config import TrainConfig

NO_BEST: dict[str, Any] = {"phase": None, "epoch": None, "step": None, "partial": False, "val_loss": math.inf}


@dataclass
class LoopState:
    """Where the loop stands, its early-stopping state and running counts, and what ``best.pt`` holds.

    Every checkpoint stores these fields under their names (``to_checkpoint``, in this order) and a
    resume reads them back (``from_checkpoint``: a field an older checkpoint lacks keeps its start value).
    """

    epoch: int = 0  # epochs done
    step: int = 0  # training steps taken
    epoch_pos: int = 0  # steps done in the current epoch
    phase: str = "mse"
    phase_epoch: int = 0  # epochs done in the current phase
    best_metric: float = math.inf  # the phase's best validation loss (early stopping)
    best_epoch: int | None = None
    bad_epochs: int = 0  # epochs since the phase's best
    done: bool = False
    stop_reason: str | None = None  # "epochs" | "patience" | "max_steps"
    epoch_loss_sum: float = 0.0  # running train loss of the epoch
    epoch_loss_n: int = 0
    train_s: float = 0.0  # wall time in training steps
    samples_seen: int = 0  # samples stepped
    best: dict[str, Any] = field(default_factory=lambda: dict(NO_BEST))  # what best.pt holds (take_best)

    @classmethod
    def start(cls, cfg: TrainConfig) -> "LoopState":
        """A fresh run's state: the MSE phase first, unless the recipe has none."""
        return cls(phase="mse" if cfg.mse_epochs else "nll")

    @classmethod
    def from_checkpoint(cls, ckpt: dict[str, Any], cfg: TrainConfig) -> "LoopState":
        s = replace(cls.start(cfg), **{f.name: ckpt[f.name] for f in fields(cls) if f.name in ckpt})
        if "best" not in ckpt:
            s.best = _resumed_best(ckpt)
        return s

    def to_checkpoint(self) -> dict[str, Any]:
        return asdict(self)


def end_of_epoch(s: LoopState, val_loss: float, cfg: TrainConfig) -> bool:
    """Update the loop state ``s`` after an epoch's validation; True when it is the phase's best so far.

    Counts the epoch, tracks the best validation loss of the phase and the epochs without improvement;
    a phase ends after its epochs or ``patience`` epochs without improvement: MSE hands over to NLL
    (the best-loss comparison restarts, the losses differ), NLL (or an MSE-only recipe) ends the run.
    """
    improved = bool(val_loss < s.best_metric)
    if improved:
        s.best_metric, s.best_epoch, s.bad_epochs = val_loss, s.epoch + 1, 0
    else:
        s.bad_epochs += 1
    s.epoch, s.epoch_pos, s.phase_epoch = s.epoch + 1, 0, s.phase_epoch + 1
    phase_len = cfg.mse_epochs if s.phase == "mse" else cfg.nll_epochs
    out_of_patience = bool(cfg.patience) and s.bad_epochs >= cfg.patience
    if s.phase_epoch >= phase_len or out_of_patience:
        if s.phase == "mse" and cfg.nll_epochs > 0:
            s.phase, s.phase_epoch, s.best_metric, s.bad_epochs = "nll", 0, math.inf, 0
        else:
            s.done = True
            s.stop_reason = "patience" if s.phase_epoch < phase_len else "epochs"
    return improved


def take_best(s: LoopState, phase: str, val_loss: float, epoch: int, partial: bool) -> bool:
    """Whether the checkpoint just validated (trained in ``phase``) becomes ``best.pt``; if so it is
    recorded in ``s.best``. The first checkpoint of a later phase always does (an MSE loss and an NLL
    loss are not comparable, and only the NLL phase trains the maneuver heads and σ); a later one of the
    same phase does when its validation loss is lower (a non-finite loss counts as +inf)."""
    loss = val_loss if math.isfinite(val_loss) else math.inf
    if s.best["phase"] == phase and not loss < s.best["val_loss"]:
        return False
    s.best = {"phase": phase, "epoch": epoch, "step": s.step, "partial": partial, "val_loss": loss}
    return True


def phases_run(s: LoopState, steps_per_epoch: int) -> list[str]:
    """The phases in which at least one training step was taken, from the loop position alone (every
    NLL step lies in the current phase's full epochs plus the current one's first ``epoch_pos``)."""
    nll_steps = s.phase_epoch * steps_per_epoch + s.epoch_pos if s.phase == "nll" else 0
    return [p for p, n in (("mse", s.step - nll_steps), ("nll", nll_steps)) if n > 0]


def _resumed_best(ckpt: dict[str, Any]) -> dict[str, Any]:
    """``LoopState.best`` of a checkpoint written before it was recorded: the phase's best validation
    loss (reset at each phase change), when there is one."""
    if ckpt.get("best_epoch") is None or not math.isfinite(float(ckpt.get("best_metric", math.inf))):
        return dict(NO_BEST)
    return {"phase": ckpt.get("phase"), "epoch": ckpt["best_epoch"], "step": None, "partial": False,
            "val_loss": float(ckpt["best_metric"])}
