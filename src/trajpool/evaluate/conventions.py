"""Point conventions beside Deo's (docs/reference.md §7): which single trajectory of a mixture is scored.

The headline RMSE scores the mean of the most probable mode (Deo & Trivedi's convention, the paper's).
Two more are reported for every model with the nine maneuver modes, under ``point_conventions``:

- ``mixture_mean``: Σ_m P(m) μ_m, the point that minimises the expected squared error under the model's
  own mixture. It hedges between a lane change and lane keeping where the most probable mode cannot.
- ``true_lateral_mode``: the most probable mode *within the true lateral maneuver* — a diagnostic that
  reads the label, never a prediction. Its gap to the headline is what a perfect choice of the lateral
  mode would gain; its gap to the truth is what the mode's own trajectory misses.

Each has the RMSE at 1–5 s with its lateral and longitudinal parts per subset, over the same samples and
keep weight as the headline.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
import torch

from trajpool.data.batch_types import Batch
from trajpool.evaluate.metrics import SubsetSums, summarise
from trajpool.models.prediction import Prediction

NUM_MANEUVER_MODES = 9


def _true_lateral_mode(pred: Prediction, batch: Batch) -> torch.Tensor:
    lat = batch.lat.long().to(pred.log_weights.device)
    within = pred.log_weights.view(-1, 3, 3)[torch.arange(len(lat), device=lat.device), lat]  # (B, 3) lon
    return pred.mode_xy(lat * 3 + within.argmax(-1))


POINT_CONVENTIONS: dict[str, Callable[[Prediction, Batch], torch.Tensor]] = {
    "mixture_mean": lambda pred, batch: pred.mixture_xy,
    "true_lateral_mode": _true_lateral_mode,
}


def applies(pred: Prediction) -> bool:
    """The conventions need the nine maneuver modes (a one-mode model's point is its only mode)."""
    return pred.num_modes == NUM_MANEUVER_MODES


def add_points(sums: dict[str, SubsetSums], pred: Prediction, batch: Batch) -> None:
    """Each convention's point of one batch into its sums (created on first use)."""
    for name, point in POINT_CONVENTIONS.items():
        xy = point(pred, batch).float()
        sums.setdefault(name, SubsetSums()).add(point_xy=xy, modes_xy=xy.unsqueeze(1),
                                                nll=torch.zeros_like(batch.fut_mask, dtype=xy.dtype),
                                                fut_xy=batch.fut_xy.float(), fut_mask=batch.fut_mask, cls=batch.cls)


def convention_table(sums: dict[str, SubsetSums], horizon: str, class_weights: np.ndarray
                     ) -> dict[str, dict[str, dict[str, Any]]] | None:
    """{convention: {subset: {"rmse", "rmse_lat", "rmse_lon"}}}; None when no convention applied."""
    if not sums:
        return None
    out = {}
    for name, s in sums.items():
        subsets = summarise(s, horizon, class_weights=class_weights)["subsets"]
        out[name] = {k: {key: v[key] for key in ("rmse", "rmse_lat", "rmse_lon")} for k, v in subsets.items()}
    return out
