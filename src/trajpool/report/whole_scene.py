"""Whole-scene pictures: one frame t of a recording with every vehicle of its scene (``evaluate/scenes.py``).

Each vehicle is drawn with its 3 s of history, its recorded 5 s future and a model's most likely future
(the most probable joint mode, K = 1: each vehicle's most probable mode, since the joint modes of a
per-vehicle model are the product of its marginals), and as its length × width box at t, placed and
oriented as the scene metrics place and orient it (``vehicle_boxes`` along the heading at t). Where two
predicted boxes overlap (``pair_overlaps``, the metric's own test), both boxes are drawn at the first step
they do, outlined in red, with that step's time. Positions are the road's metres (the recording's
origin): y along the road to the right, x across it downwards (the median lane on top), as in
``report.scene``; one metre is the same length both ways. A road longer than ``STRIP_M`` is cut into
strips stacked top to bottom, so that the boxes stay large enough to see.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple, Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Polygon

from trajpool.constants import MODEL_DT
from trajpool.evaluate.scenes import boxes_overlap, pair_overlaps, step_headings, vehicle_boxes
from trajpool.report.figures import new_figure
from trajpool.report.scene import LANE_WIDTH

STRIP_M = 200.0  # the road shown per strip (m): a 640 m road becomes four strips
STRIP_OVERLAP_M = 3.0  # each strip reaches this far into its neighbours (a box on the cut is seen whole)
WIDTH_IN = 14.0
OVERLAP_COLOUR = "#D62728"  # red outline of the predicted boxes that overlap
OVERLAP_GID = "overlap"  # the overlap boxes' gid (what a test or a script looks for)
BOX_GID = "vehicle"  # the boxes at t
HISTORY_COLOUR = "0.55"
RECORDED_COLOUR = "k"
MODEL_COLOUR = "#0072B2"


class Overlap(NamedTuple):
    """Vehicles ``first`` < ``second`` (positions in the scene) whose boxes overlap, first at future
    step ``step`` (0: t + 0.2 s)."""

    first: int
    second: int
    step: int

    @property
    def time_s(self) -> float:
        """Seconds after t of the step."""
        return (self.step + 1) * MODEL_DT


def first_overlaps(front: np.ndarray, heading_t: np.ndarray, length: np.ndarray, width: np.ndarray) -> list[Overlap]:
    """Every pair of N vehicles whose boxes along the future front positions ``front`` (N, T, 2) overlap,
    with the first step they do: ``pair_overlaps`` finds the pairs (the scene metric's test), and the
    same boxes (``step_headings``, ``vehicle_boxes``, ``boxes_overlap``) are tested step by step for them."""
    front = np.asarray(front, dtype=np.float64)
    length, width = np.asarray(length, dtype=np.float64), np.asarray(width, dtype=np.float64)
    first, second, hit = pair_overlaps(front, heading_t, length, width)
    if not hit.any():
        return []
    centre, axis, half = vehicle_boxes(front, step_headings(front, heading_t), length[:, None], width[:, None])
    a, b = first[hit], second[hit]
    per_step = boxes_overlap(centre[a], axis[a], half[a], centre[b], axis[b], half[b])  # (P, T)
    return [Overlap(int(i), int(j), int(np.argmax(row))) for i, j, row in zip(a, b, per_step) if row.any()]


def box_corners(front: np.ndarray, heading: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """(…, 4, 2) corners (x, y) of the boxes ``vehicle_boxes`` makes, in order around the box."""
    centre, axis, half = vehicle_boxes(front, heading, length, width)
    across = np.stack((-axis[..., 1], axis[..., 0]), axis=-1)
    signs = np.array([(1, 1), (1, -1), (-1, -1), (-1, 1)], dtype=np.float64)  # (4, 2): along, across
    along = half[..., None, 0:1] * signs[:, 0:1] * axis[..., None, :]
    side = half[..., None, 1:2] * signs[:, 1:2] * across[..., None, :]
    return centre[..., None, :] + along + side


@dataclass(frozen=True)
class WholeScene:
    """One scene as drawn: per vehicle (N) its id, front-bumper position at t ``origin`` (N, 2), history
    (N, 16, 2), recorded future (N, 25, 2), the model's most likely future ``pred`` (N, 25, 2; None: the
    recorded tracks only), heading at t (N,) and size (N,), all in the road's metres; where it is, which
    model drew the futures, its minSADE_1 / minSFDE_1 (m) and the lane markings (x, m)."""

    vehicle: np.ndarray
    origin: np.ndarray
    hist: np.ndarray
    fut: np.ndarray
    pred: np.ndarray | None
    heading: np.ndarray
    length: np.ndarray
    width: np.ndarray
    recording: str = ""
    frame: int = 0
    set_name: str = "test"
    model: str = ""
    colour: str = MODEL_COLOUR
    sade: float | None = None
    sfde: float | None = None
    lane_bounds: tuple[float, ...] | None = None

    def __len__(self) -> int:
        return int(len(self.vehicle))

    def overlaps(self, predicted: bool = True) -> list[Overlap]:
        """The overlapping pairs of the predicted futures (or the recorded ones), first step each."""
        track = self.pred if predicted else self.fut
        if track is None or len(self) < 2:
            return []
        return first_overlaps(track, self.heading, self.length, self.width)

    def extent(self) -> tuple[float, float, float, float]:
        """(y_lo, y_hi, x_lo, x_hi) of everything drawn, boxes included."""
        tracks = [self.hist, self.fut] + ([self.pred] if self.pred is not None else [])
        pts = np.concatenate([t.reshape(-1, 2) for t in tracks] + [self.origin])
        reach = float(np.max(self.length)) if len(self) else 0.0
        return (float(pts[:, 1].min()) - reach, float(pts[:, 1].max()) + reach, float(pts[:, 0].min()) - 1.0,
                float(pts[:, 0].max()) + 1.0)


def strips(lo: float, hi: float, length: float = STRIP_M) -> list[tuple[float, float]]:
    """The road from ``lo`` to ``hi`` (m) as equal strips no longer than ``length`` (plus the overlap)."""
    n = max(1, math.ceil((hi - lo) / length))
    step = (hi - lo) / n
    return [(lo + k * step - (STRIP_OVERLAP_M if k else 0.0), lo + (k + 1) * step + (STRIP_OVERLAP_M if k < n - 1
                                                                                       else 0.0)) for k in range(n)]


def lateral_range(scenes: Sequence[WholeScene]) -> tuple[float, float, tuple[float, ...]]:
    """(x_lo, x_hi, markings): the lanes of the first scene with markings (else every lane the vehicles
    are in, ``LANE_WIDTH`` wide) and every point drawn, half a metre beyond."""
    xs = [v for s in scenes for v in s.extent()[2:]]
    bounds = next((s.lane_bounds for s in scenes if s.lane_bounds), None)
    if not bounds:
        k0, k1 = math.floor(min(xs) / LANE_WIDTH), math.ceil(max(xs) / LANE_WIDTH)
        bounds = tuple(k * LANE_WIDTH for k in range(k0, k1 + 1))
    return min(min(xs), min(bounds)) - 0.5, max(max(xs), max(bounds)) + 0.5, tuple(bounds)


def _polygon(corners: np.ndarray, **kw: Any) -> Polygon:
    """A box of ``box_corners`` (x, y) as a patch in plot axes (y across the page, x down it)."""
    return Polygon(corners[:, ::-1], closed=True, **kw)


def _in_view(scene: WholeScene, y_lo: float, y_hi: float) -> np.ndarray:
    """(N,) bool: the vehicles with something drawn between ``y_lo`` and ``y_hi`` (m along the road)."""
    tracks = [scene.hist, scene.fut] + ([scene.pred] if scene.pred is not None else [])
    y = np.concatenate([t[..., 1] for t in tracks] + [scene.origin[:, 1:]], axis=1)  # (N, ·)
    reach = scene.length[:, None]
    return ((y + reach >= y_lo) & (y - reach <= y_hi)).any(axis=1)


def draw_whole_scene(ax: Axes, scene: WholeScene, y_range: tuple[float, float] | None = None,
                     x_range: tuple[float, float, tuple[float, ...]] | None = None) -> list[Overlap]:
    """Draw ``scene`` on ``ax`` (the module docstring says how), the road from ``y_range`` (m; default all
    of it); returns the predicted overlaps drawn here, each pair's two boxes at its first step in red
    (patches with gid ``OVERLAP_GID``, their time beside them). The lines and boxes at t are one
    collection each (gid ``BOX_GID`` for the boxes), of the vehicles in view only."""
    x_lo, x_hi, bounds = x_range or lateral_range([scene])
    y_lo, y_hi = y_range or scene.extent()[:2]
    for b in bounds:
        ax.axhline(b, color="0.6", lw=0.6, ls="--", zorder=0)
    ax.axhspan(min(bounds), max(bounds), color="0.95", zorder=-1)
    view = np.flatnonzero(_in_view(scene, y_lo, y_hi)) if len(scene) else np.zeros(0, np.int64)
    kinds = [(scene.hist, HISTORY_COLOUR, 1.0, "-", 2), (scene.fut, RECORDED_COLOUR, 0.9, "-", 3)]
    if scene.pred is not None:
        kinds.append((scene.pred, scene.colour, 1.3, "--", 4))
    for track, colour, lw, ls, z in kinds:
        ax.add_collection(LineCollection([track[i][:, ::-1] for i in view], colors=colour, linewidths=lw,
                                         linestyles=ls, zorder=z))
    at_t = box_corners(scene.origin, scene.heading, scene.length, scene.width)
    ax.add_collection(PolyCollection([at_t[i][:, ::-1] for i in view], facecolors="0.75", edgecolors="0.2",
                                     linewidths=0.6, zorder=5, gid=BOX_GID))
    for i in view:
        ax.text(float(at_t[i][:, 1].mean()), float(at_t[i][:, 0].min()) - 0.3, str(int(scene.vehicle[i])),
                fontsize=6, ha="center", va="bottom", color="0.2", zorder=6, clip_on=True)
    drawn: list[Overlap] = []
    if scene.pred is not None and len(scene) > 1:
        heading = step_headings(scene.pred, scene.heading)  # (N, 25): the boxes' directions, as the test has them
        for pair in scene.overlaps():
            both = [pair.first, pair.second]
            where = scene.pred[both, pair.step]  # (2, 2) the fronts at the step
            reach = float(scene.length[both].max())
            if where[:, 1].max() + reach < y_lo or where[:, 1].min() - reach > y_hi:
                continue  # another strip's
            drawn.append(pair)
            for v in both:
                corners = box_corners(scene.pred[v, pair.step], heading[v, pair.step], scene.length[v],
                                      scene.width[v])
                ax.add_patch(_polygon(corners, fill=False, edgecolor=OVERLAP_COLOUR, lw=1.6, zorder=7,
                                      gid=OVERLAP_GID))
            ax.text(float(where[:, 1].mean()), float(where[:, 0].min()) - 2.2, f"{pair.time_s:.1f} s", fontsize=6,
                    color=OVERLAP_COLOUR, ha="center", va="bottom", zorder=8, clip_on=True)
    ax.set_xlim(y_lo, y_hi)
    ax.set_ylim(x_hi, x_lo)  # lateral axis downwards: the median lane on top
    ax.set_aspect("equal", adjustable="box")
    ax.tick_params(labelsize=7)
    return drawn


def _value(v: float | None, unit: str = " m") -> str:
    return "—" if v is None or not math.isfinite(v) else f"{v:.2f}{unit}"


def overlap_text(scene: WholeScene, pairs: Sequence[Overlap]) -> str:
    """"2 (vehicles 12 & 15 at 2.4 s; 30 & 31 at 4.0 s)": how many pairs, which and when they first meet."""
    if not pairs:
        return "0"
    shown = "; ".join(f"vehicles {int(scene.vehicle[p.first])} & {int(scene.vehicle[p.second])} at {p.time_s:.1f} s"
                      for p in pairs[:4])
    return f"{len(pairs)} ({shown}{'; …' if len(pairs) > 4 else ''})"


def scene_title(scenes: Sequence[WholeScene]) -> str:
    """The picture's title: set, recording, frame, vehicles and the recorded overlaps, then per model its
    minSADE_1 / minSFDE_1 and its predicted overlaps with their times."""
    first = scenes[0]
    lines = [f"{first.set_name} · {first.recording} · frame {first.frame} · {len(first)} vehicles · recorded "
             f"overlaps: {overlap_text(first, first.overlaps(predicted=False))}"]
    for s in scenes:
        if s.pred is None:
            lines.append("recorded tracks only")
            continue
        lines.append(f"{s.model}: minSADE_1 {_value(s.sade)} · minSFDE_1 {_value(s.sfde)} · predicted overlaps: "
                     f"{overlap_text(s, s.overlaps())}")
    return "\n".join(lines)


def whole_scene_figure(scenes: Sequence[WholeScene], title: str | None = None) -> Figure:
    """One frame drawn by each of ``scenes`` (the same vehicles; one model's futures each) at one scale:
    per strip of the road one panel per model, one above the other, and one legend below."""
    scenes = list(scenes)
    if not scenes:
        raise ValueError("whole_scene_figure needs at least one scene")
    ext = np.array([s.extent() for s in scenes])
    pieces = strips(float(ext[:, 0].min()), float(ext[:, 1].max()))
    x_range = lateral_range(scenes)
    axes_in = WIDTH_IN - 1.6
    strip_len = max(b - a for a, b in pieces)
    panel_in = max(0.5, axes_in * (x_range[1] - x_range[0]) / strip_len)
    rows = len(pieces) * len(scenes)
    lines = (title or scene_title(scenes)).count("\n") + 1
    fig = new_figure(WIDTH_IN, rows * (panel_in + 0.32) + 0.22 * lines + 0.7)
    axes = fig.subplots(rows, 1, squeeze=False)[:, 0]
    for k, (a, b) in enumerate(pieces):
        for m, s in enumerate(scenes):
            ax = axes[k * len(scenes) + m]
            draw_whole_scene(ax, s, (a, b), x_range)
            ax.set_ylabel(f"{s.model or 'recorded'}\nx (m)", fontsize=7)
            if k == len(pieces) - 1 and m == len(scenes) - 1:
                ax.set_xlabel("y along the road (m)", fontsize=7)
    fig.suptitle(title or scene_title(scenes), fontsize=8, x=0.01, ha="left")
    handles: list[Any] = [Line2D([], [], color=HISTORY_COLOUR, lw=1.0, label="history (3 s)"),
                          Line2D([], [], color=RECORDED_COLOUR, lw=0.9, label="recorded future (5 s)")]
    handles += [Line2D([], [], color=s.colour, lw=1.3, ls="--", label=f"{s.model}: most likely future (K = 1)")
                for s in scenes if s.pred is not None]
    handles += [Patch(facecolor="0.75", edgecolor="0.2", label="vehicle at t (length × width), its id above"),
                Patch(fill=False, edgecolor=OVERLAP_COLOUR, lw=1.6,
                      label="predicted boxes that overlap, at the first step (its time beside them)")]
    fig.legend(handles=handles, loc="outside lower center", ncols=3, fontsize=7, frameon=False)
    return fig


__all__ = ["Overlap", "WholeScene", "box_corners", "draw_whole_scene", "first_overlaps", "scene_title", "strips",
           "whole_scene_figure"]
