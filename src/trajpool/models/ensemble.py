"""A deep ensemble: several trained runs of one model (other seeds) predicting as one (beyond the paper).

Independently trained networks err differently off their training scenes, so their average errs
less; it costs the members' training and inference, said wherever a result of one is reported.

What the ensemble predicts, per maneuver combination m (the members' modes are the same nine):
- P(m) is the mean of the members' P_e(m) (``log_weights``; the point prediction is still the mean
  of the most probable combination, docs/reference.md §5), and P(lat), P(lon) the means of theirs (the logits);
- given m, the members' Gaussians form a mixture weighted by α_e = P_e(m) / Σ_e P_e(m) (which member
  the ensemble believes, given the maneuver); the ensemble's Gaussian for m is that mixture's exact
  mean Σ α_e μ_e and covariance Σ α_e (Σ_e + (μ_e − μ)(μ_e − μ)ᵀ), in the members' output space —
  the moment match, so the NLL, the point prediction and minADE all read one Gaussian per mode.
Members must share the representation, the output space, the neighbourhood, the maneuver module and
the features their batches are assembled with (checked), since one batch feeds all of them and their
Gaussians are averaged in one space.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, cast

import torch
from torch import nn

from trajpool.data.batch_types import Batch
from trajpool.models.prediction import Prediction

if TYPE_CHECKING:
    from trajpool.models.protocol import TrajectoryPredictor


class Ensemble(nn.Module):
    """``Ensemble(members)(batch, modes)`` → one ``Prediction`` (see the module docstring)."""

    def __init__(self, members: Sequence[TrajectoryPredictor], name: str | None = None) -> None:
        super().__init__()
        if len(members) < 2:
            raise ValueError(f"an ensemble needs at least 2 members, got {len(members)}")
        first = members[0]
        for i, member in enumerate(members[1:], start=1):
            for attr in ("representation", "neighbourhood", "maneuvers", "output_space"):
                if getattr(member, attr, None) != getattr(first, attr, None):
                    raise ValueError(f"ensemble member {i} has {attr}={getattr(member, attr, None)!r}, member 0 "
                                     f"{getattr(first, attr, None)!r}: the members must predict alike")
        self.members = nn.ModuleList(cast(Sequence[nn.Module], members))
        self.representation: str = first.representation
        self.neighbourhood: str = first.neighbourhood
        self.maneuvers: bool = bool(getattr(first, "maneuvers", False))
        self.output_space: str = str(getattr(first, "output_space", "native"))  # evaluate --json reports it
        base = str(getattr(first, "name", "model"))
        self.name = name if name is not None else f"{base}_ens{len(members)}"
        self.trainable = False

    @property
    def models(self) -> list[TrajectoryPredictor]:
        """The members, typed (``members`` is their ``nn.ModuleList``)."""
        return cast("list[TrajectoryPredictor]", list(self.members))

    def forward(self, batch: Batch, modes: str = "true") -> Prediction:
        return combine([member(batch, modes) for member in self.models])


def _mean_log_prob(logits: Sequence[torch.Tensor]) -> torch.Tensor:
    """log of the mean of the softmax probabilities of ``logits`` (each (B, C))."""
    stacked = torch.stack([torch.log_softmax(x, dim=-1) for x in logits])  # (E, B, C)
    return torch.logsumexp(stacked, dim=0) - math.log(len(logits))


def combine(preds: Sequence[Prediction]) -> Prediction:
    """The ensemble of ``preds`` (one per member, same batch, same modes): per mode the moment match of
    the members' Gaussians weighted by their probability of the mode; weights and logits averaged in
    probability."""
    first = preds[0]
    if any(p.mean.shape != first.mean.shape or p.representation != first.representation for p in preds):
        raise ValueError("ensemble members returned predictions of different shapes or representations: "
                         + ", ".join(f"{p.representation} {tuple(p.mean.shape)}" for p in preds))
    n = len(preds)
    log_w = torch.stack([torch.log_softmax(p.log_weights, dim=1) for p in preds])  # (E, B, M), normalised
    log_mix = torch.logsumexp(log_w, dim=0) - math.log(n)  # (B, M)
    alpha = torch.softmax(log_w, dim=0)  # (E, B, M): P_e(m) / Σ_e P_e(m)
    a = alpha[..., None, None]  # (E, B, M, 1, 1)
    means = torch.stack([p.mean for p in preds])  # (E, B, M, 25, D)
    mean = (a * means).sum(dim=0)
    dev = means - mean
    covs = torch.stack([p.covariance for p in preds])  # (E, B, M, 25, D, D)
    cov = (a[..., None] * (covs + dev[..., :, None] * dev[..., None, :])).sum(dim=0)
    tril = torch.linalg.cholesky(cov)
    lat = None if first.lat_logits is None else _mean_log_prob([p.lat_logits for p in preds])  # type: ignore[misc]
    lon = None if first.lon_logits is None else _mean_log_prob([p.lon_logits for p in preds])  # type: ignore[misc]
    return Prediction(first.representation, mean, tril, log_mix, lat, lon)

