"""Scene pictures: one sample's lanes, ego, neighbours, history, true future and predicted modes.

Drawn in road axes: longitudinal y (m, direction of travel) to the right, lateral x (m) downwards
(x grows to the right of travel, so the median lane is at the top), both relative to O, the ego's
position at the prediction time t. Covariance ellipses are 1σ and 2σ contours of ``Prediction.cov_xy``
(first order for polar models).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse, Rectangle

from trajpool.constants import CLASS_NAMES, LAT_NAMES, LON_NAMES, MODEL_DT
from trajpool.report.figures import new_figure

LANE_WIDTH = 3.66  # m, 12 ft (NGSIM and the simulated scenes)
ELLIPSE_STEPS = (4, 9, 14, 19, 24)  # future step indices at 1 … 5 s


@dataclass(frozen=True)
class SceneSample:
    """One sample as NumPy arrays (Cartesian metres relative to O)."""

    hist_xy: np.ndarray  # (16, 2)
    fut_xy: np.ndarray  # (25, 2)
    fut_mask: np.ndarray  # (25,) bool
    nbr_xy: np.ndarray  # (K, 16, 2) valid neighbours only
    mean_xy: np.ndarray  # (M, 25, 2) predicted means per mode
    cov_xy: np.ndarray  # (M, 25, 2, 2)
    probs: np.ndarray  # (M,) mode probabilities
    cls: int = 0  # evaluation class index (CLASS_NAMES)
    lat: int = 0
    lon: int = 0
    index: int = -1  # sample index in the dataset
    lane_bounds: tuple[float, ...] | None = None  # lateral positions (m, relative to O) of lane markings
    recording: str | None = None  # where the sample is: its recording's name, vehicle id and frame at t
    vehicle: int | None = None
    frame: int | None = None

    @classmethod
    def from_batch(cls, batch, pred, i: int, lane_bounds: Sequence[float] | np.ndarray | None = None,
                   key: tuple[str, int, int] | None = None) -> "SceneSample":
        """Sample ``i`` of a ``Batch`` and its ``Prediction`` (any M); ``key``: (recording name, vehicle,
        frame) of the sample (``Dataset.sample_keys``)."""
        mask = batch.nbr_mask[i].detach().cpu().numpy().astype(bool)
        return cls(
            hist_xy=batch.hist_xy[i].detach().cpu().numpy(),
            fut_xy=batch.fut_xy[i].detach().cpu().numpy(),
            fut_mask=batch.fut_mask[i].detach().cpu().numpy().astype(bool),
            nbr_xy=batch.nbr_xy[i].detach().cpu().numpy()[mask],
            mean_xy=pred.mean_xy[i].detach().cpu().double().numpy(),
            cov_xy=pred.cov_xy[i].detach().cpu().double().numpy(),
            probs=pred.log_weights[i].detach().cpu().double().softmax(-1).numpy()
            if pred.log_weights.shape[1] > 1 else np.ones(1),
            cls=int(batch.cls[i]), lat=int(batch.lat[i]), lon=int(batch.lon[i]), index=int(batch.index[i]),
            lane_bounds=None if lane_bounds is None else tuple(float(b) for b in lane_bounds),
            recording=None if key is None else str(key[0]), vehicle=None if key is None else int(key[1]),
            frame=None if key is None else int(key[2]),
        )

    @property
    def truth(self) -> str:
        """"true left/constant": the sample's lateral and longitudinal maneuver ("" where unknown)."""
        return f"true {LAT_NAMES[self.lat]}/{LON_NAMES[self.lon]}" if 0 <= self.lat < 3 and 0 <= self.lon < 3 else ""

    @property
    def where(self) -> str:
        """"vehicle 1234 at frame 5678 (us101-sim-s7)", or the sample index where the key is unknown."""
        if self.vehicle is None or self.frame is None:
            return f"sample {self.index}"
        return f"vehicle {self.vehicle} at frame {self.frame}" + (f" ({self.recording})" if self.recording else "")


def default_lane_bounds(nbr_x_now: np.ndarray, lane_width: float = LANE_WIDTH) -> tuple[float, ...]:
    """Lane markings assuming the ego is on its lane centre at t, covering every neighbour's x (m)."""
    reach = max([abs(float(v)) for v in nbr_x_now] + [lane_width])
    n = int(math.ceil(reach / lane_width - 0.5)) + 1
    return tuple((k + 0.5) * lane_width for k in range(-n, n))


def ellipse_params(cov: np.ndarray, nsig: float) -> tuple[float, float, float]:
    """(width, height, angle in degrees) of the ``nsig``-σ contour of a 2×2 covariance in plot axes.

    The plot's horizontal axis is y (longitudinal) and the vertical one x (lateral), so the covariance is
    read with its axes swapped: [[Σyy, Σyx], [Σxy, Σxx]].
    """
    c = np.array([[cov[1, 1], cov[1, 0]], [cov[0, 1], cov[0, 0]]], dtype=float)
    vals, vecs = np.linalg.eigh(c)
    vals = np.clip(vals, 0.0, None)
    major = vecs[:, 1]
    angle = math.degrees(math.atan2(major[1], major[0]))
    return 2 * nsig * math.sqrt(vals[1]), 2 * nsig * math.sqrt(vals[0]), angle


def mode_name(m: int, num_modes: int) -> str:
    if num_modes == 1:
        return "prediction"
    return f"{LAT_NAMES[m // 3]}/{LON_NAMES[m % 3]}"


MODE_COLOURS = ("#D55E00", "#E69F00", "#009E73", "#CC79A7")  # Okabe–Ito, most probable first
EGO_COLOUR = "#0072B2"
SCENE_WIDTH_IN = 12.0
MARGIN_M = 6.0  # road shown beyond the farthest point drawn, along the road
MIN_PROB = 0.05  # modes less probable than this are not drawn


def scene_limits(s: SceneSample) -> tuple[tuple[float, float], tuple[float, ...]]:
    """((y_lo, y_hi) along the road, the lane markings drawn): everything drawn plus a margin, and the
    markings of the lanes near the scene (every lane a point lies in, plus one either side)."""
    nbr_now = s.nbr_xy[:, -1] if len(s.nbr_xy) else np.zeros((0, 2))
    bounds = s.lane_bounds if s.lane_bounds is not None else default_lane_bounds(nbr_now[:, 0])
    shown = s.mean_xy[s.probs >= MIN_PROB] if (s.probs >= MIN_PROB).any() else s.mean_xy[[int(np.argmax(s.probs))]]
    xs = np.concatenate([s.hist_xy[:, 0], s.fut_xy[s.fut_mask][:, 0], s.nbr_xy[..., 0].ravel(), shown[..., 0].ravel()])
    lo, hi = min(float(xs.min()), -LANE_WIDTH) - LANE_WIDTH, max(float(xs.max()), LANE_WIDTH) + LANE_WIDTH
    near = tuple(b for b in bounds if lo <= b <= hi)
    bounds = near if len(near) >= 2 else default_lane_bounds(nbr_now[:, 0])
    fut = s.fut_xy[s.fut_mask]
    ys = [s.hist_xy[:, 1], fut[:, 1], s.mean_xy[..., 1].ravel()]
    if len(s.nbr_xy):
        ys.append(s.nbr_xy[..., 1].ravel())
    y_all = np.concatenate([v for v in ys if len(v)])
    return (float(np.min(y_all)) - MARGIN_M, float(np.max(y_all)) + MARGIN_M), bounds


def draw_scene(ax: Axes, s: SceneSample, max_modes: int = 3, min_prob: float = MIN_PROB,
               title: str | None = None) -> None:
    """Draw one scene on ``ax`` (see the module docstring for the axes), one metre the same length
    along and across the road, so that the ellipses keep their shape."""
    (y_lo, y_hi), bounds = scene_limits(s)
    for b in bounds:
        ax.axhline(b, color="0.6", lw=0.8, ls="--", zorder=0)
    ax.axhspan(min(bounds), max(bounds), color="0.94", zorder=-1)

    # neighbours: history line and a box at t (vehicle ~4.5 m × 1.8 m, front bumper at the position)
    for k, track in enumerate(s.nbr_xy):
        ax.plot(track[:, 1], track[:, 0], color="0.45", lw=1, label="neighbour history" if k == 0 else None)
        x0, y0 = track[-1]
        ax.add_patch(Rectangle((y0 - 4.5, x0 - 0.9), 4.5, 1.8, facecolor="0.7", edgecolor="0.3", lw=0.6))
    ax.add_patch(Rectangle((-4.5, -0.9), 4.5, 1.8, facecolor=EGO_COLOUR, edgecolor="k", lw=0.8, zorder=5))
    ax.plot(s.hist_xy[:, 1], s.hist_xy[:, 0], color=EGO_COLOUR, lw=2, label="ego history (3 s)")
    fut = s.fut_xy[s.fut_mask]
    if len(fut):
        ax.plot(fut[:, 1], fut[:, 0], color="k", lw=2, label="ground truth (5 s)")

    order = np.argsort(-s.probs)
    shown = [m for m in order[:max_modes] if s.probs[m] >= min_prob] or [int(order[0])]
    for rank, m in enumerate(shown):
        colour = MODE_COLOURS[rank % len(MODE_COLOURS)]
        mean = s.mean_xy[m]
        ax.plot(mean[:, 1], mean[:, 0], color=colour, lw=1.8, ls="-" if rank == 0 else "--",
                label=f"mode {rank + 1}: {mode_name(int(m), len(s.probs))} p={s.probs[m]:.2f}")
        for step in ELLIPSE_STEPS:
            for nsig, alpha in ((1.0, 0.35), (2.0, 0.15)):
                w, h, ang = ellipse_params(s.cov_xy[m, step], nsig)
                ax.add_patch(Ellipse((mean[step, 1], mean[step, 0]), w, h, angle=ang, facecolor=colour,
                                     alpha=alpha, edgecolor=colour, lw=0.5))
    ax.set_xlim(y_lo, y_hi)
    ax.set_ylim(max(bounds) + 0.5, min(bounds) - 0.5)  # lateral axis downwards: median lane on top
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("longitudinal y (m, relative to the ego at t)")
    ax.set_ylabel("lateral x (m)")
    cls_name = CLASS_NAMES[s.cls] if 0 <= s.cls < len(CLASS_NAMES) else str(s.cls)
    ax.set_title(title or f"{cls_name} · {s.where} · {s.truth}", fontsize=9, loc="left")


def scene_figure(samples: Sequence[SceneSample], titles: Sequence[str] | None = None) -> Figure:
    """Scenes stacked vertically, one panel each at equal scale along and across the road (each
    panel's height follows its lanes' width), one legend below them."""
    samples = list(samples)
    axes_in = SCENE_WIDTH_IN - 3.4  # the axes' width, less the lateral label and the modes' legend
    heights = []
    for s in samples:
        (y_lo, y_hi), bounds = scene_limits(s)
        heights.append(max(0.8, axes_in * (max(bounds) - min(bounds) + 1.0) / max(y_hi - y_lo, 1.0)))
    fig = new_figure(SCENE_WIDTH_IN, sum(h + 0.8 for h in heights) + 0.5)
    axes = fig.subplots(max(1, len(samples)), 1, squeeze=False, gridspec_kw={"height_ratios": heights})[:, 0]
    common: dict[str, Any] = {}
    for i, (ax, s) in enumerate(zip(axes, samples)):
        draw_scene(ax, s, title=None if titles is None else titles[i])
        modes = [(h, label) for h, label in zip(*ax.get_legend_handles_labels()) if label.startswith("mode ")]
        for h, label in zip(*ax.get_legend_handles_labels()):
            if not label.startswith("mode "):
                common.setdefault(label, h)
        ax.legend([h for h, _ in modes], [label for _, label in modes], loc="upper left", bbox_to_anchor=(1.01, 1.0),
                  fontsize=7, frameon=False, borderaxespad=0.0)
    fig.legend(list(common.values()), list(common), loc="outside lower center", ncols=4, fontsize=7, frameon=False)
    return fig


def final_errors(pred, batch) -> np.ndarray:
    """(B,) Euclidean error (m) of the point prediction at each sample's last valid future step."""
    err = (pred.point_xy - batch.fut_xy).norm(dim=-1)  # (B, 25)
    mask = batch.fut_mask
    steps = np.arange(mask.shape[1])
    last = (mask.cpu().numpy() * (steps + 1)).max(axis=1) - 1  # -1 where no valid step
    e = err.detach().cpu().numpy()[np.arange(len(last)), np.clip(last, 0, None)]
    e[last < 0] = np.nan
    return e


def pick_samples(errors: np.ndarray, cls: np.ndarray) -> dict[str, dict[str, int]]:
    """Per class present: the position of its median-error ("chosen") and worst-error sample."""
    out: dict[str, dict[str, int]] = {}
    for c, name in enumerate(CLASS_NAMES):
        idx = np.flatnonzero((cls == c) & np.isfinite(errors))
        if not len(idx):
            continue
        order = idx[np.argsort(errors[idx], kind="stable")]
        out[name] = {"chosen": int(order[len(order) // 2]), "worst": int(order[-1])}
    return out


__all__ = ["SceneSample", "draw_scene", "scene_figure", "final_errors", "pick_samples", "ellipse_params",
           "default_lane_bounds", "MODEL_DT"]
