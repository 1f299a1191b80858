"""Export a trained model for deployment: TorchScript (``torch.jit.trace``) or ONNX.

The exported graph takes plain tensors and returns plain tensors, for every mode at once:

    inputs   hist (B, 16, F) float32 · nbr_hist (B, K, 16, F) float32 · nbr_mask (B, K) bool ·
             nbr_cell (B, K) int64 (grid cell col*13 + row, −1 outside the grid)
             [· ego_context (B, 9) float32, for a model with ``lane_context``: ``data/lanes.py`` COLUMNS]
             [· ego_motion (B, 2) float32, the ego's speed (m/s) and heading (rad, π/2 along +y) at t,
               for a model that reads them: the speed anchor (``needs_ego_motion``)]
    outputs  mean (B, M, 25, D) · scale_tril (B, M, 25, D, D) · log_weights (B, M)

in the model's own output representation (``features.representations``), M = 9 with maneuver
recognition, else 1. Inputs are the raw features the batch assembly produces (the model normalises
them itself); the batch and the number of neighbours K (0 included) may differ from the example used
for tracing.
"""

from __future__ import annotations

import contextlib
import logging
import math
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterator

import torch
from torch import nn

from trajpool.constants import FUT_LEN, GRID_CELL_LEN, GRID_HALF_LEN, GRID_ROWS, HIST_LEN
from trajpool.data.batch_types import Batch
from trajpool.data.lanes import CONTEXT_DIM as LANE_CONTEXT_DIM
from trajpool.data.lanes import MAX_LANES
from trajpool.errors import CheckpointError, TrajpoolError
from trajpool.features import model_features
from trajpool.features.frames import from_moving, longitudinal_speed
from trajpool.features.representations import representation
from trajpool.io import atomic_path
from trajpool.models.protocol import TrajectoryPredictor
from trajpool.train.run import open_run

if TYPE_CHECKING:
    from trajpool.train.run import Run

log = logging.getLogger(__name__)

FORMATS = ("torchscript", "onnx")
INPUT_NAMES = ("hist", "nbr_hist", "nbr_mask", "nbr_cell")
CONTEXT_INPUT = "ego_context"  # an input only for models with the lane context
MOTION_INPUT = "ego_motion"  # an input only for models that read the ego's speed and heading at t
OUTPUT_NAMES = ("mean", "scale_tril", "log_weights")
# the loggers of the ONNX exporter and its optimiser: ~1,600 INFO lines (every folded constant, every
# deduplicated initializer) and a warning per torchvision operator it cannot register, for one model
EXPORTER_LOGGERS = ("torch.onnx", "torch.export", "torch._export", "onnxscript", "onnx_ir")


def needs_ego_motion(model: TrajectoryPredictor, frame: str = "fixed") -> bool:
    """Whether ``model``'s prediction depends on the ego's speed and heading at t, which the history
    features alone do not give: the speed anchor, the ``cv_speed`` baseline, and a model that reads the
    fixed-frame ``hist_xy`` (the kinematic baselines) fed moving-frame features, which need the speed
    to come back."""
    return getattr(model, "anchor", "none") == "speed" or bool(getattr(model, "reads_ego_motion", False)) or \
        (frame == "moving" and bool(getattr(model, "reads_history_xy", False)))


def input_names(model: TrajectoryPredictor, frame: str = "fixed") -> tuple[str, ...]:
    """The exported graph's inputs for ``model`` (``frame``: its features' ``FeatureConfig.frame``)."""
    return INPUT_NAMES + ((CONTEXT_INPUT,) if model_features(model)["lane_context"] else ()) + \
        ((MOTION_INPUT,) if needs_ego_motion(model, frame) else ())


class ExportWrapper(nn.Module):
    """``model(batch, modes="all")`` as a function of the input tensors (``input_names``)."""

    def __init__(self, model: TrajectoryPredictor, frame: str = "fixed"):
        super().__init__()
        self.model = model.eval()
        self.representation = str(model.representation)
        self.frame = frame
        self.context = model_features(model)["lane_context"]
        self.motion = needs_ego_motion(model, frame)

    def _xy(self, feats: torch.Tensor) -> torch.Tensor:
        """Cartesian metres of history features (for models that look at ``hist_xy``, e.g. ``cv``)."""
        return representation(self.representation).to_xy(feats)

    def forward(self, hist: torch.Tensor, nbr_hist: torch.Tensor, nbr_mask: torch.Tensor,
                nbr_cell: torch.Tensor, *extra: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``extra``: ``ego_context`` then ``ego_motion``, each where the model takes it."""
        if len(extra) != self.context + self.motion:
            names = INPUT_NAMES + ((CONTEXT_INPUT,) if self.context else ()) + ((MOTION_INPUT,) if self.motion else ())
            raise TypeError(f"the exported model takes {', '.join(names)}; got {4 + len(extra)} inputs")
        ego_context = extra[0] if self.context else None
        motion = extra[-1] if self.motion else None
        d = representation(self.representation).output_dim
        # one extra, masked neighbour so that K = 0 (nobody around) takes the same graph as K > 0
        pad = hist[:, :1, 0]  # (B, 1): shapes taken from hist, so they hold for K = 0 too
        nbr_hist = torch.cat((nbr_hist, torch.zeros_like(hist).unsqueeze(1)), dim=1)
        nbr_mask = torch.cat((nbr_mask, torch.zeros_like(pad, dtype=torch.bool)), dim=1)
        nbr_cell = torch.cat((nbr_cell, torch.full_like(pad, -1, dtype=torch.int64)), dim=1)
        fut = hist.new_zeros((hist.shape[0], FUT_LEN, d))
        zeros_b = hist[:, 0, 0] * 0.0
        labels = torch.zeros_like(hist[:, 0, 0], dtype=torch.int64)
        speed, heading = (motion[:, 0], motion[:, 1]) if motion is not None else (zeros_b, zeros_b + math.pi / 2)
        hist_xy = self._xy(hist)
        if self.frame == "moving" and self.representation == "cartesian":  # back to the fixed frame about O
            hist_xy = from_moving(hist_xy, longitudinal_speed(speed, heading))
        batch = Batch(
            representation=self.representation, hist=hist, nbr_hist=nbr_hist, nbr_mask=nbr_mask,
            nbr_cell=nbr_cell, fut=fut, fut_mask=fut[..., 0] > 0.0, hist_xy=hist_xy,
            fut_xy=fut[..., :2], nbr_xy=self._xy(nbr_hist), ego_speed=speed,
            ego_heading=heading, lat=labels, lon=labels, cls=labels, index=labels,
            ego_context=ego_context,
        )
        pred = self.model(batch, modes="all")
        return pred.mean, pred.scale_tril, pred.log_weights


def example_inputs(model: TrajectoryPredictor, batch: int = 4, neighbours: int = 6, seed: int = 0,
                   frame: str = "fixed") -> tuple[torch.Tensor, ...]:
    """Plausible random inputs (metres, radians) of the shapes the exported graph takes."""
    g = torch.Generator().manual_seed(seed)
    rep = str(model.representation)
    representation(rep)  # KeyError for a representation it does not know
    t = torch.linspace(-3.0, 0.0, HIST_LEN)
    y = (15.0 + 5.0 * torch.rand(batch, neighbours + 1, 1, generator=g)) * t  # (B, K+1, 16)
    y = y + torch.cat((torch.zeros(batch, 1, 1), 30.0 * torch.rand(batch, neighbours, 1, generator=g) - 15.0), 1)
    x = torch.randn(batch, neighbours + 1, HIST_LEN, generator=g) * 0.2
    x[:, 1:] += 3.66 * torch.randint(-1, 2, (batch, neighbours, 1), generator=g)
    xy = torch.stack((x, y), -1)  # (B, K+1, 16, 2)
    if rep == "cartesian":
        feats = xy
    else:
        r = xy.norm(dim=-1).clamp_min(1e-3)
        phi = torch.atan2(xy[..., 1], xy[..., 0])
        chans = [r, phi]
        if rep == "polar_vr":
            chans.append(torch.randn(r.shape, generator=g))
        feats = torch.stack(chans, -1)
    hist, nbr_hist = feats[:, 0].contiguous(), feats[:, 1:].contiguous()
    nbr_mask = torch.rand(batch, neighbours, generator=g) < 0.8
    col = (x[:, 1:, -1] / 3.66).round().clamp(-1, 1).to(torch.int64) + 1
    row = ((y[:, 1:, -1] + GRID_HALF_LEN) / GRID_CELL_LEN + 0.5).floor().clamp(0, GRID_ROWS - 1).to(torch.int64)
    nbr_cell = torch.where(nbr_mask, col * GRID_ROWS + row, torch.full_like(col, -1))
    nbr_hist = nbr_hist * nbr_mask[..., None, None]
    names = input_names(model, frame)
    inputs: tuple[torch.Tensor, ...] = (hist, nbr_hist, nbr_mask, nbr_cell)
    if CONTEXT_INPUT in names:
        context = torch.randint(0, MAX_LANES + 1, (batch, LANE_CONTEXT_DIM), generator=g).float()
        context[:, 0] = torch.rand(batch, generator=g) * 3.66 - 1.83  # offset within the lane, m
        inputs += (context,)
    if MOTION_INPUT in names:  # speed 5–30 m/s, heading within 0.05 rad of +y
        inputs += (torch.stack((5.0 + 25.0 * torch.rand(batch, generator=g),
                                math.pi / 2 + 0.1 * torch.rand(batch, generator=g) - 0.05), dim=1),)
    return inputs


def export_model(model: TrajectoryPredictor, fmt: str, out: str | Path, frame: str = "fixed",
                 verbose: bool = False) -> Path:
    """Write ``model`` as TorchScript (``.pt``) or ONNX (``.onnx``) to ``out``; returns the path.
    ``frame``: the frame of the features it was trained on (``FeatureConfig.frame``); ``verbose``: let the
    ONNX exporter's own log lines through (``EXPORTER_LOGGERS``; errors always pass)."""
    if fmt not in FORMATS:
        raise TrajpoolError(f"unknown export format {fmt!r}; valid: {', '.join(FORMATS)}")
    out = Path(out)
    wrapper = ExportWrapper(model, frame).eval()
    example = example_inputs(model, frame=frame)
    with torch.no_grad(), atomic_path(out) as tmp:
        if fmt == "torchscript":
            with warnings.catch_warnings():  # shape branches (K == 0) are safe: the wrapper pads K ≥ 1
                warnings.simplefilter("ignore", torch.jit.TracerWarning)
                traced = torch.jit.trace(wrapper, example, check_trace=False)
            traced.save(str(tmp))
        else:
            with contextlib.nullcontext() if verbose else _quiet(EXPORTER_LOGGERS):
                _export_onnx(wrapper, example, tmp, input_names(model, frame))
    log.debug("exported %s as %s to %s", model.name, fmt, out)
    return out


def _export_onnx(wrapper: nn.Module, example: tuple[torch.Tensor, ...], path: Path, names: tuple[str, ...]) -> None:
    """torch.export (batch and neighbour count dynamic) → the ONNX exporter → ``path``."""
    batch = torch.export.Dim("batch", min=1)
    nbrs = torch.export.Dim("neighbours", min=1)
    shapes = {"hist": {0: batch}, "nbr_hist": {0: batch, 1: nbrs}, "nbr_mask": {0: batch, 1: nbrs},
              "nbr_cell": {0: batch, 1: nbrs}, CONTEXT_INPUT: {0: batch}, MOTION_INPUT: {0: batch}}
    # positional, the optional inputs as one tuple: the wrapper takes them as *extra
    dynamic: tuple[Any, ...] = tuple(shapes[name] for name in names[:4])
    if names[4:]:
        dynamic += (tuple(shapes[name] for name in names[4:]),)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # LSTM flat-weight and deprecation notices of the exporter
        program = torch.export.export(wrapper, example, dynamic_shapes=dynamic)
        onnx_program = torch.onnx.export(program, dynamo=True, input_names=list(names),
                                         output_names=list(OUTPUT_NAMES), verbose=False)
    if onnx_program is None:  # only when given a file to write (f=), which this call never is
        raise TrajpoolError("the ONNX exporter returned no program")
    onnx_program.save(str(path))


@contextlib.contextmanager
def _quiet(names: tuple[str, ...]) -> Iterator[None]:
    """Only errors from the loggers ``names`` (and their children) while inside; their levels restored after."""
    loggers = [logging.getLogger(n) for n in names]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def export_checkpoint(checkpoint: str | Path, fmt: str, out: str | Path | None = None, verbose: bool = False) -> Path:
    """A run folder or checkpoint → exported file (default: beside it, ``<model>.pt`` / ``<model>.onnx``)."""
    return export_run(open_run(checkpoint), fmt, out, verbose)


def export_run(run: Run, fmt: str, out: str | Path | None = None, verbose: bool = False) -> Path:
    """``export_checkpoint`` of a run already open (``train.run.open_run``)."""
    model, file = run.model, run.checkpoint
    if fmt not in FORMATS:
        raise TrajpoolError(f"unknown export format {fmt!r}; valid: {', '.join(FORMATS)}")
    if out is None:
        out = file.with_name(f"{model.name}.{'pt' if fmt == 'torchscript' else 'onnx'}")
    if Path(out).resolve() == Path(file).resolve():
        raise CheckpointError(f"{out}: refusing to overwrite the checkpoint itself")
    return export_model(model, fmt, out, frame=run.features.frame, verbose=verbose)
