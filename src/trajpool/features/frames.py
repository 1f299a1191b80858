"""Frames of the Cartesian history inputs (docs/reference.md §4): fixed about O, or moving with the ego.

``fixed`` (the paper): a history point is its offset from O, the ego at t. ``moving`` (trajpool's
recipe for the Cartesian models): the same offset in a frame that moves along the road (+y) with the
ego's longitudinal speed at t, y_j − v_y(t)·(t_j − t), for the ego and its neighbours alike, so that
constant-speed driving looks the same at every speed and a neighbour's history shows its motion
relative to the ego (what Polar-Vr's Vr gives the polar models). Lateral positions, the targets and
``Batch.hist_xy`` stay in the fixed frame.

The batch assembly goes into the frame (numpy, ``moving_shift``); the export wrapper comes back from it
(torch, ``from_moving``) for models that read ``hist_xy``. Both read the same times ``HIST_TIMES``.
"""

from __future__ import annotations

import typing
from typing import Literal

import numpy as np
import torch

from trajpool.constants import DOWNSAMPLE, HIST_FRAMES, RAW_RATE_HZ

Frame = Literal["fixed", "moving"]
FRAMES: tuple[str, ...] = typing.get_args(Frame)
HIST_TIMES = (np.arange(-HIST_FRAMES, 1, DOWNSAMPLE) / RAW_RATE_HZ).astype(np.float32)  # (16,) s, −3.0 … 0


def longitudinal_speed(speed: np.ndarray | torch.Tensor, heading: np.ndarray | torch.Tensor):
    """v_y = speed · sin(heading) (heading π/2 along +y), numpy or torch."""
    sin = np.sin(heading) if isinstance(heading, np.ndarray) else torch.sin(heading)
    return speed * sin


def moving_shift(v_y: np.ndarray) -> np.ndarray:
    """(B, 16, 2) float32 what ``moving`` subtracts from a fixed-frame history: (0, v_y(t)·(t_j − t))."""
    shift = np.zeros((len(v_y), len(HIST_TIMES), 2), dtype=np.float32)
    shift[..., 1] = v_y[:, None] * HIST_TIMES
    return shift


def from_moving(hist: torch.Tensor, v_y: torch.Tensor) -> torch.Tensor:
    """(B, 16, 2) moving-frame history → fixed frame about O (``v_y`` (B,) m/s at t)."""
    times = torch.from_numpy(HIST_TIMES).to(hist.device, hist.dtype)
    return torch.stack((hist[..., 0], hist[..., 1] + v_y.unsqueeze(1) * times), dim=-1)
