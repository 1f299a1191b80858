"""Prediction for users: a trained model applied to a track table (or any file the data layer reads).

``Predictor.from_checkpoint(path).predict(tracks, at=None, vehicles=None)`` returns, for every
(vehicle, frame) asked for, the mixture the model predicts over the next 5 s: the modes (lateral ×
longitudinal maneuver), their probabilities, the means and the covariances of the position. They come
in the source's own coordinates, units and frame numbers (NGSIM: feet, Local_X/Local_Y, Frame_ID;
highD: its image axes in metres and 25 Hz frames; an in-memory table: the units it states), through
the inverse its reader recorded (``tracks.SourceFrame``), or in trajpool's metric frame
(``frame="trajpool"``, docs/reference.md §1). Every asked-for pair without a prediction is in
``skipped`` with the reason. Every vehicle of a frame goes through the model in one batched call.
The file format, ``SCHEMA_VERSION``, is docs/predictions.md's.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from trajpool.constants import FUT_LEN, HIST_FRAMES, LAT_NAMES, LON_NAMES, MODEL_DT, NUM_MODES, RAW_RATE_HZ
from trajpool.data.batch import BatchAssembler
from trajpool.data.build import PrepareConfig
from trajpool.data.cleaning import clean
from trajpool.data.dataset import Dataset
from trajpool.data.lanes import LaneMap
from trajpool.data.readers import is_sorted, read_tracks
from trajpool.data.readers.units import check_units
from trajpool.data.tracks import (
    COLUMNS,
    LENGTH_UNITS,
    TRAJPOOL_AXES,
    RecordingInfo,
    SourceFrame,
    TrackTable,
    lane_roles_for,
    normalise_location,
)
from trajpool.errors import InputError, TrajpoolError
from trajpool.evaluate.evaluate import predictions
from trajpool.features import FeatureConfig
from trajpool.io import atomic_path, write_text_atomic
from trajpool.skips import describe_skips, explain_skips
from trajpool.train.run import load_ensemble, open_run

if TYPE_CHECKING:
    from trajpool.models.protocol import PredictingModule, TrajectoryPredictor

log = logging.getLogger(__name__)

SCHEMA_VERSION = 2  # of the prediction files (docs/predictions.md has the history)
FRAMES = ("source", "trajpool")  # the coordinates a result is given in
TRAJPOOL_REQUIRED = ("vehicle", "frame", "x", "y", "lane")
DEFAULTS = {"recording": 0, "accel": 0.0, "length": 4.5, "width": 1.8, "vclass": 2}  # SI
LENGTH_COLUMNS = ("x", "y", "speed", "accel", "length", "width")  # in the table's units (per second, per s²)
LOGGED_SKIPS = 10  # skipped pairs named in the log; the output lists every one


def load_inference_model(path: str | Path) -> tuple[TrajectoryPredictor, dict[str, Any], Path]:
    """(model in eval mode, feature settings, checkpoint file) of a run folder (its ``best.pt``) or a
    checkpoint: ``trajpool.train.run.open_run``, which refuses settings that do not fit the model."""
    run = open_run(path)
    return run.model, asdict(run.features), run.checkpoint


def as_track_table(tracks: Any, location: str | None = None, units: str | None = None) -> TrackTable:
    """A ``TrackTable`` from a TrackTable (metres already), a pandas DataFrame or a dict of NumPy arrays.

    A DataFrame or dict must state its ``units``: "m" (x, y, length, width in m, speed in m/s, accel in
    m/s²) or "ft" (feet, ft/s, ft/s², as NGSIM): feet read as metres would put every prediction 3.3×
    too far, so a table without units is refused, and so is one whose values only make sense in
    other units (``readers/units.py``). Required columns: vehicle, frame (10 Hz), x, y, lane; optional:
    recording, speed (estimated from the displacement when absent), accel, length, width, vclass. A
    table without recordings gets one recording per distinct ``recording`` value, with ``location``'s
    lane roles; its source frame is the table's own axes and units.
    """
    if isinstance(tracks, TrackTable):
        if units not in (None, "m"):
            raise InputError("<tracks>", f"units={units!r}: a TrackTable is in metres (its reader converted it)")
        return tracks
    if hasattr(tracks, "to_dict") and hasattr(tracks, "columns"):  # pandas DataFrame
        cols = {str(c): tracks[c].to_numpy() for c in tracks.columns}
    elif isinstance(tracks, Mapping):
        cols = {str(k): np.asarray(v) for k, v in tracks.items()}
    else:
        raise TypeError(f"tracks must be a TrackTable, a pandas DataFrame or a dict of arrays, "
                        f"not {type(tracks).__name__}")
    if units not in LENGTH_UNITS:
        raise InputError("<tracks>", f"{'no units given' if units is None else f'units={units!r}'}: a DataFrame or "
                                     "dict must state them, units='m' (x, y, length, width in m, speed in m/s, "
                                     "accel in m/s²) or units='ft' (feet, ft/s, ft/s², as NGSIM)")
    missing = [c for c in TRAJPOOL_REQUIRED if c not in cols]
    if missing:
        raise InputError("<tracks>", f"missing column(s) {', '.join(missing)}; expected the track-table "
                                     f"columns {', '.join(COLUMNS)}")
    given = set(cols)
    n = len(cols["frame"])
    for name in LENGTH_COLUMNS:
        if name in cols:
            cols[name] = np.asarray(cols[name], np.float64) / LENGTH_UNITS[units]  # → m, m/s, m/s²
    for name, value in DEFAULTS.items():
        if name not in cols:
            cols[name] = np.full(n, value)
    for name in COLUMNS:
        if name != "speed" and len(cols[name]) != n:
            raise InputError("<tracks>", f"column {name} has {len(cols[name])} rows, frame has {n}")
    order = np.lexsort((cols["frame"], cols["vehicle"], cols["recording"]))
    cols = {k: np.asarray(v)[order] for k, v in cols.items() if k in COLUMNS}
    displacement = _speed_from_positions(cols)
    if "speed" not in cols:
        cols["speed"] = displacement
    check_units(cols, given, units, displacement)
    recs = np.unique(cols["recording"])
    source = SourceFrame(units=units, axes=f"as given: {TRAJPOOL_AXES}")
    recordings = [RecordingInfo(name=f"recording-{int(r)}", source="<memory>", location=normalise_location(location),
                                lane_roles=lane_roles_for(location), extra={"source_frame": source.to_json()})
                  for r in recs]
    cols["recording"] = np.searchsorted(recs, cols["recording"])
    return TrackTable.from_columns(cols, recordings)


def _speed_from_positions(cols: Mapping[str, np.ndarray], rate_hz: float = 10.0) -> np.ndarray:
    """m/s from the displacement to the previous frame of the same track (the next one at a track start).

    Causal, like every model input at t (docs/reference.md §4): a backward difference, so a table cut at t gives
    the same speeds at rows ≤ t as the full table. The one forward difference, at a track's first
    row, uses its second row, which precedes every t at which that track is an input (3 s of
    history are needed). Rows are sorted by (recording, vehicle, frame) here.
    """
    x, y = np.asarray(cols["x"], float), np.asarray(cols["y"], float)
    same = (np.diff(cols["vehicle"]) == 0) & (np.diff(cols["recording"]) == 0)
    dt = np.diff(cols["frame"]).astype(float) / rate_hz
    step = np.hypot(np.diff(x), np.diff(y)) / np.where(dt > 0, dt, np.inf)
    speed = np.zeros(len(x))
    speed[1:] = np.where(same, step, 0.0)
    starts = np.flatnonzero(np.concatenate(([True], ~same)))
    nxt = np.minimum(starts + 1, len(x) - 1)
    speed[starts] = np.where(np.concatenate((same, [False]))[starts], speed[nxt], 0.0)
    return speed


@dataclass(frozen=True)
class PredictionResult:
    """Predictions for N (vehicle, frame) pairs with M modes over 25 steps (0.2 s … 5 s).

    Positions are in ``coordinates``: "source" (each recording's own axes, ``units`` and frame numbers,
    ``sources``) or "trajpool" (metres, x lateral, y along travel, 10 Hz frames). Column j of ``probs``,
    ``mean_rel`` and ``cov`` is mode ``modes[:, j]``; all of them unless ``top`` kept fewer."""

    model: str
    recording: list[str]  # (N,) recording names
    vehicle: np.ndarray  # (N,) int64
    frame: np.ndarray  # (N,) int64, the prediction time t
    origin: np.ndarray  # (N, 2) the vehicle's position at t
    probs: np.ndarray  # (N, M) mode probabilities
    mean_rel: np.ndarray  # (N, M, 25, 2) position means relative to the origin
    cov: np.ndarray | None  # (N, M, 25, 2, 2) position covariances (units²); None: point predictions only
    modes: np.ndarray  # (N, M) int64 mode index of each column
    n_modes: int  # the model's modes (9 with maneuver recognition, else 1)
    sources: dict[str, SourceFrame]  # recording name → its map from trajpool's frame to the source's
    coordinates: str = "trajpool"
    units: str = "m"
    skipped: list[dict[str, Any]] = field(default_factory=list)  # asked-for pairs without a prediction, and why

    @property
    def mean(self) -> np.ndarray:
        """(N, M, 25, 2) absolute position means."""
        return self.mean_rel + self.origin[:, None, None, :]

    @property
    def times_s(self) -> np.ndarray:
        return MODEL_DT * np.arange(1, FUT_LEN + 1)

    def __len__(self) -> int:
        return len(self.vehicle)

    def mode_names(self) -> list[tuple[str, str]]:
        """(lat, lon) of each of the model's modes, by mode index."""
        if self.n_modes == 1:
            return [("all", "all")]
        return [(LAT_NAMES[k // 3], LON_NAMES[k % 3]) for k in range(self.n_modes)]

    def top(self, k: int, covariances: bool = True) -> "PredictionResult":
        """The ``k`` most probable modes of each prediction, most probable first (probabilities as
        predicted, not renormalised); without ``covariances``, none."""
        order = np.argsort(-self.probs, axis=1, kind="stable")[:, :k]
        pick = lambda a: np.take_along_axis(a, order.reshape(order.shape + (1,) * (a.ndim - 2)), axis=1)  # noqa: E731
        return replace(self, probs=pick(self.probs), modes=pick(self.modes), mean_rel=pick(self.mean_rel),
                       cov=pick(self.cov) if covariances and self.cov is not None else None)

    def to_source(self) -> "PredictionResult":
        """This result in each recording's own coordinates, units and frame numbers (its ``SourceFrame``)."""
        if self.coordinates == "source":
            return self
        units = {self.sources[name].units for name in set(self.recording)}
        if len(units) > 1:
            raise InputError("<tracks>", f"the recordings are in different units ({', '.join(sorted(units))}): "
                                         "predict them separately, or in trajpool's frame")
        origin, mean_rel, cov = self.origin.copy(), self.mean_rel.copy(), None if self.cov is None else self.cov.copy()
        frame = self.frame.astype(np.float64)
        names = np.asarray(self.recording, dtype=object)
        for name in set(self.recording):
            sel, sf = names == name, self.sources[name]
            origin[sel], mean_rel[sel], frame[sel] = (sf.positions(origin[sel]), sf.displacements(mean_rel[sel]),
                                                      sf.frames(frame[sel]))
            if cov is not None:
                cov[sel] = sf.covariances(cov[sel])
        if not np.allclose(frame, np.rint(frame)):
            raise InputError("<tracks>", "a prediction time falls between two source frames: predict with "
                                         "frame='source', which keeps to whole source frames")
        return replace(self, origin=origin, mean_rel=mean_rel, cov=cov, frame=np.rint(frame).astype(np.int64),
                       coordinates="source", units=units.pop() if units else "m")

    def recordings_json(self) -> list[dict[str, Any]]:
        """Per recording: the names, rate, axes and point of the coordinates, and the map to the source's."""
        out = []
        for name, sf in self.sources.items():
            own = self.coordinates == "source"
            x, y, frame = sf.names if own else ("x", "y", "frame")
            out.append({"name": name, "x": x, "y": y, "frame": frame,
                        "frame_rate_hz": sf.frame_rate if own else RAW_RATE_HZ,
                        "axes": sf.axes if own else TRAJPOOL_AXES, "point": sf.point, "source_frame": sf.to_json()})
        return out

    def header(self) -> dict[str, Any]:
        """What the file says about itself: version, model, coordinates, units, axes, content."""
        recordings, u = self.recordings_json(), self.units
        axes = {r["axes"] for r in recordings}
        return {"schema_version": SCHEMA_VERSION, "model": self.model, "coordinates": self.coordinates,
                "units": {"position": u, "covariance": f"{u}^2", "time": "s"},
                "axes": axes.pop() if len(axes) == 1 else "per recording (see recordings)",
                "recordings": recordings, "times_s": np.round(self.times_s, 3).tolist(),
                "modes_per_prediction": int(self.probs.shape[1]), "covariances": self.cov is not None}

    def to_json(self) -> dict[str, Any]:
        """One JSON object: the header, per (vehicle, frame) the modes (most probable first), the skipped pairs."""
        names = self.mode_names()
        mean = self.mean
        preds = []
        for i in range(len(self)):
            modes = []
            for j in np.argsort(-self.probs[i], kind="stable"):
                m = int(self.modes[i, j])
                entry = {"mode": m, "lat": names[m][0], "lon": names[m][1], "probability": float(self.probs[i, j]),
                         "mean": np.round(mean[i, j], 4).tolist(),
                         "mean_rel": np.round(self.mean_rel[i, j], 4).tolist()}
                if self.cov is not None:
                    entry["cov"] = np.round(self.cov[i, j], 5).tolist()
                modes.append(entry)
            preds.append({"recording": self.recording[i], "vehicle": int(self.vehicle[i]),
                          "frame": int(self.frame[i]), "origin": np.round(self.origin[i], 4).tolist(),
                          "modes": modes})
        return {**self.header(), "predictions": preds, "skipped": self.skipped}

    def to_columns(self) -> dict[str, np.ndarray]:
        """Long format, one row per (vehicle, frame, mode, step): the parquet / DataFrame layout."""
        n, m, t = self.mean_rel.shape[:3]
        names = self.mode_names()
        rep = lambda a: np.repeat(np.asarray(a), m * t)  # noqa: E731 - per-sample value on each row
        mode = np.repeat(self.modes.reshape(-1), t)
        mean, rel = self.mean.reshape(-1, 2), self.mean_rel.reshape(-1, 2)
        cols = {
            "recording": rep(self.recording), "vehicle": rep(self.vehicle), "frame": rep(self.frame),
            "mode": mode, "lat": np.array([names[k][0] for k in mode]), "lon": np.array([names[k][1] for k in mode]),
            "probability": np.repeat(self.probs.reshape(-1), t), "step": np.tile(np.arange(1, t + 1), n * m),
            "t_s": np.tile(self.times_s, n * m), "x": mean[:, 0], "y": mean[:, 1], "dx": rel[:, 0], "dy": rel[:, 1],
        }
        if self.cov is not None:
            cov = self.cov.reshape(-1, 2, 2)
            cols.update(var_x=cov[:, 0, 0], cov_xy=cov[:, 0, 1], var_y=cov[:, 1, 1])
        return cols

    def write(self, path: str | Path) -> Path:
        """``.json`` (nested, compact) or ``.parquet`` (long format, the header in its metadata), atomically."""
        path = Path(path)
        if path.suffix == ".json":
            write_text_atomic(path, json.dumps(self.to_json(), separators=(",", ":")) + "\n")
        elif path.suffix == ".parquet":
            head = self.header()
            meta = {k: v if isinstance(v, str) else json.dumps(v) for k, v in head.items()}
            meta.update(units=f"{self.units}, {self.units}^2, s", skipped=json.dumps(self.skipped))
            table = pa.table(self.to_columns()).replace_schema_metadata(meta)
            with atomic_path(path) as tmp:
                pq.write_table(table, tmp)
        else:
            raise InputError(path, "output must end in .json or .parquet")
        return path


class NoPrediction(InputError):
    """Nothing asked for can be predicted; ``skipped`` says why for each pair."""

    def __init__(self, path: object, message: str, skipped: list[dict[str, Any]]):
        super().__init__(path, message)
        self.skipped = skipped


def resolve_device(spec: str | torch.device) -> torch.device:
    """cpu, cuda or cuda:N, refused with the reason when this machine has no such device."""
    try:
        device = torch.device(spec)
    except (RuntimeError, TypeError):
        raise TrajpoolError(f"--device {spec!r}: expected cpu, cuda or cuda:N") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise TrajpoolError(f"--device {spec}: no CUDA device is available (use --device cpu)")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise TrajpoolError(f"--device {spec}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    elif device.type != "cpu":
        raise TrajpoolError(f"--device {spec!r}: expected cpu, cuda or cuda:N")
    return device


def _check_options(frame: str, top_k: int | None) -> None:
    if frame not in FRAMES:
        raise InputError("frame", f"expected one of {', '.join(FRAMES)}, got {frame!r}")
    if top_k is not None and top_k < 1:
        raise InputError("top_k", f"expected at least 1 mode, got {top_k}")


class Predictor:
    """A trained model plus the feature settings it was trained with."""

    def __init__(self, model: PredictingModule, features: Mapping[str, Any], batch_size: int = 1024,
                 bf16: bool = False, lane_map: LaneMap | None = None, device: str | torch.device = "cpu"):
        """``bf16``: run the network under bfloat16 autocast (on a CPU: AMX/AVX-512-BF16): 2–3× lower
        latency for 64 agents × 9 modes on the 2-core dev CPU (``benchmarks/run.py``). Measured with a
        trained Polar-Vr on 177 vehicles: the most probable mode's means within 5 cm of float32, but
        3 % of the (vehicle, mode) pairs — unlikely maneuvers, p ≈ 0.01 — off by 0.5–9 m. Off by default.
        ``lane_map``: the map a model with the lane context reads (``from_checkpoint``: the run's); such a
        model without one is refused, since its input at t would otherwise be made up.
        ``device``: cpu, cuda or cuda:N."""
        self.device = resolve_device(device)
        self.model = model.eval().to(self.device)
        self.features = dict(features)
        self.batch_size = batch_size
        self.bf16 = bool(bf16)
        self.lane_map = lane_map
        if self.features.get("lane_context") and lane_map is None:
            raise TrajpoolError(f"model {getattr(model, 'name', 'model')!r} reads the lane context, and no lane map "
                                "was given: predict with the run folder (it carries lane_map.npz) or give one "
                                "(--map FILE; `trajpool map --data DATASET --out FILE` writes a dataset's)")

    @classmethod
    def from_checkpoint(cls, path: str | Path | Sequence[str | Path], batch_size: int = 1024,
                        bf16: bool = False, lane_map: str | Path | LaneMap | None = None,
                        device: str | torch.device = "cpu") -> "Predictor":
        """The model of a run folder or checkpoint ``path``; several: their ensemble (``models.ensemble``).
        ``lane_map``: a map (file) to read instead of the run's own."""
        paths = [path] if isinstance(path, (str, Path)) else list(path)
        model: PredictingModule
        if len(paths) > 1:
            model, fc, runs = load_ensemble([str(p) for p in paths])
            digests = {r.lane_map.digest if r.lane_map else None for r in runs}
            if len(digests) > 1 and lane_map is None:
                raise TrajpoolError(f"{', '.join(map(str, paths))}: the members were trained with other lane maps; "
                                    "give one with --map")
            run = runs[0]
        else:
            run = open_run(paths[0])
            model, fc = run.model, run.features
        chosen = LaneMap.load(lane_map) if isinstance(lane_map, (str, Path)) else lane_map
        return cls(model, asdict(fc), batch_size=batch_size, bf16=bf16,
                   lane_map=chosen if chosen is not None else run.lane_map, device=device)

    def predict(self, tracks: Any, at: int | Sequence[int] | None = None, vehicles: Sequence[int] | None = None,
                location: str | None = None, *, units: str | None = None, frame: str = "source",
                top_k: int | None = None, point_only: bool = False) -> PredictionResult:
        """Predict ``vehicles`` (default: all present) at frames ``at`` (default: each recording's last frame).

        ``tracks``: a TrackTable or a DataFrame / dict of arrays in ``units`` (see ``as_track_table``).
        ``frame``: "source" (positions, covariances and frame numbers, ``at`` included, in each
        recording's own; highD's 25 Hz frames are taken back to the latest whole source frame on the
        10 Hz grid) or "trajpool" (metres, docs/reference.md §1, 10 Hz frames). ``top_k``: the K most
        probable modes only; ``point_only``: the most probable mode's mean, no covariances. A vehicle
        needs 3 s of history at t; each asked-for pair without a prediction is in ``skipped`` with why
        (and logged); no prediction at all is a ``NoPrediction`` error with the reasons.
        """
        _check_options(frame, top_k)  # before the table is read: the cheap refusals first
        raw = as_track_table(tracks, location, units)
        return self.predict_rows(raw if is_sorted(raw) else raw.sort(), at, vehicles, frame=frame, top_k=top_k,
                                 point_only=point_only)

    def predict_rows(self, raw: TrackTable, at: int | Sequence[int] | None = None,
                     vehicles: Sequence[int] | None = None, *, frame: str = "source", top_k: int | None = None,
                     point_only: bool = False, cleaned: TrackTable | None = None,
                     config: PrepareConfig | None = None, refuse_empty: bool = True,
                     log_skips: bool = True) -> PredictionResult:
        """The one way from rows to predictions: ``predict`` after reading its input, and
        ``streaming.StreamingPredictor`` with the rows it holds, so both build every input alike.

        ``raw``: a track table sorted by (recording, vehicle, frame), in metres; ``cleaned``: ``clean(raw)``'s
        table when the caller made it already; ``config``: how samples are made (``PrepareConfig``; the
        streaming predictor fixes its ``speed_source``); ``refuse_empty``: no prediction at all is a
        ``NoPrediction`` error (``predict``), else an empty result with the skipped pairs; ``log_skips``: log
        them (a stream of frames would log every vehicle that enters). The rest as ``predict``.
        """
        _check_options(frame, top_k)
        if cleaned is None:
            cleaned, report = clean(raw)
            log.debug("cleaning: %s", report.summary())
        table = cleaned
        frames_of = [r.source_frame() if frame == "source" else SourceFrame() for r in raw.recordings]

        def own(r: int, k: int) -> float:
            """The number the user sees for 10 Hz frame ``k`` of recording ``r``."""
            return float(frames_of[r].frames(k))

        pairs = self._pairs(table, frames_of, at)
        triples = self._samples(table, pairs, vehicles)
        skipped = explain_skips(raw, table, pairs, vehicles, triples, own)
        sources = {r.name: r.source_frame() for r in raw.recordings}
        if not len(triples) and not refuse_empty:
            return self._empty(sources, frame, skipped, point_only, top_k)
        if not len(triples):
            ready = len(self._samples(table, pairs, None)) if vehicles is not None else 0
            there = ("other vehicle(s) have 3 s of history at that frame" if len(pairs) == 1 else
                     "other (vehicle, frame) pair(s) have 3 s of history at those frames")
            raise NoPrediction(", ".join(dict.fromkeys(r.source for r in raw.recordings)) or "<tracks>",
                               "nothing to predict: " + describe_skips(skipped, LOGGED_SKIPS, "")
                               + (f" ({ready} {there})" if ready else ""), skipped)
        if skipped and log_skips:
            (log.warning if vehicles is not None else log.info)(
                "%d asked-for (vehicle, frame) pair(s) without a prediction: %s", len(skipped),
                describe_skips(skipped, LOGGED_SKIPS))
        result = self._run(table, triples, sources, skipped, config)
        if top_k is not None or point_only:
            result = result.top(1 if point_only else int(top_k or 1), covariances=not point_only)
        return result.to_source() if frame == "source" else result

    @property
    def n_modes(self) -> int:
        """Modes per prediction: 9 for a model with maneuver recognition, else 1."""
        return NUM_MODES if getattr(self.model, "maneuvers", False) else 1

    def _empty(self, sources: dict[str, SourceFrame], frame: str, skipped: list[dict[str, Any]], point_only: bool,
               top_k: int | None) -> PredictionResult:
        """No prediction, in the coordinates asked for (``to_source`` cannot tell an empty result's units)."""
        m = 1 if point_only else min(self.n_modes, top_k or self.n_modes)
        units = {sf.units for sf in sources.values()} if frame == "source" else {"m"}
        return PredictionResult(
            model=str(getattr(self.model, "name", type(self.model).__name__)), recording=[],
            vehicle=np.zeros(0, np.int64), frame=np.zeros(0, np.int64), origin=np.zeros((0, 2)),
            probs=np.zeros((0, m)), mean_rel=np.zeros((0, m, FUT_LEN, 2)),
            cov=None if point_only else np.zeros((0, m, FUT_LEN, 2, 2)), modes=np.zeros((0, m), np.int64),
            n_modes=self.n_modes, sources=sources, coordinates=frame, units=units.pop() if len(units) == 1 else "m",
            skipped=skipped)

    def _run(self, table: TrackTable, triples: np.ndarray, sources: dict[str, SourceFrame],
             skipped: list[dict[str, Any]], config: PrepareConfig | None = None) -> PredictionResult:
        """The model over the samples ``triples`` of the cleaned ``table``, in trajpool's frame."""
        dataset = Dataset.from_tracks(table, config, samples=triples, lane_map=self.lane_map)
        assembler = BatchAssembler(dataset, FeatureConfig.from_mapping(self.features))
        out: dict[str, list[np.ndarray]] = {k: [] for k in ("probs", "mean_rel", "cov")}
        for _, _, pred in predictions(self.model, assembler, np.arange(dataset.num_samples), batch_size=self.batch_size,
                                      device=self.device, amp=self.bf16, cpu_bf16=self.bf16):  # a chunk: one call
            out["probs"].append(pred.log_weights.double().softmax(-1).cpu().numpy())
            out["mean_rel"].append(pred.mean_xy.double().cpu().numpy())
            out["cov"].append(pred.cov_xy.double().cpu().numpy())
        keys = dataset.sample_keys()
        rows = np.asarray(dataset.samples["row"])
        origin = np.stack((np.asarray(dataset.tracks["x"])[rows], np.asarray(dataset.tracks["y"])[rows]), axis=1)
        names = [r.name for r in table.recordings]
        probs = np.concatenate(out["probs"])
        return PredictionResult(
            # any module that returns a Prediction may predict (a wrapper, a stand-in): not all have a name
            model=str(getattr(self.model, "name", type(self.model).__name__)),
            recording=[names[int(r)] for r in keys["recording"]],
            vehicle=np.asarray(keys["vehicle"], np.int64), frame=np.asarray(keys["frame"], np.int64),
            origin=origin.astype(np.float64), probs=probs, mean_rel=np.concatenate(out["mean_rel"]),
            cov=np.concatenate(out["cov"]), modes=np.tile(np.arange(probs.shape[1], dtype=np.int64), (len(probs), 1)),
            n_modes=probs.shape[1], sources=sources, skipped=skipped)

    @staticmethod
    def _pairs(table: TrackTable, frames_of: list[SourceFrame], at) -> np.ndarray:
        """(P, 2) unique (recording, 10 Hz frame) asked for: ``at`` in each recording's ``frames_of`` numbers,
        taken to the latest 10 Hz frame on its grid (``SourceFrame.from_frames``; a frame moved is logged),
        or None: each recording's last frame."""
        out = []
        for r, (info, sf) in enumerate(zip(table.recordings, frames_of)):
            if at is None:
                present = table.frame[table.recording == r]
                if len(present):
                    out.append((r, int(sf.on_grid(present.max()))))
                continue
            asked = np.atleast_1d(np.asarray(at))
            ks = sf.from_frames(asked)
            for f, k, used in zip(asked.tolist(), ks.tolist(), sf.frames(ks).tolist()):
                if used != f:
                    log.info("%s: frame %g is not a time the model sees (its 10 Hz grid of whole source frames): "
                             "predicting at frame %g, %.2f s earlier", info.name, f, used, (f - used) / sf.frame_rate)
                out.append((r, int(k)))
        return np.unique(np.asarray(out, np.int64).reshape(-1, 2), axis=0)

    @staticmethod
    def _samples(table: TrackTable, pairs: np.ndarray, vehicles) -> np.ndarray:
        """(P, 3) (recording, vehicle, frame) at ``pairs`` with 3 s of history (rows t−30 … t exist)."""
        rows = np.zeros(len(table), bool)
        for r in np.unique(pairs[:, 0]):
            rows |= (table.recording == r) & np.isin(table.frame, pairs[pairs[:, 0] == r, 1])
        if vehicles is not None:
            rows &= np.isin(table.vehicle, np.asarray(vehicles, dtype=np.int64))
        pos = np.flatnonzero(rows)
        back = pos - HIST_FRAMES
        ok = back >= 0
        b = back[ok]
        ok[ok] = ((table.recording[b] == table.recording[pos[ok]]) & (table.vehicle[b] == table.vehicle[pos[ok]])
                  & (table.frame[b] == table.frame[pos[ok]] - HIST_FRAMES))  # sorted, unique ⇒ consecutive
        sel = pos[ok]
        return np.stack((table.recording[sel].astype(np.int64), table.vehicle[sel], table.frame[sel]), axis=1)


def predict_file(checkpoint: str | Path | Sequence[str | Path], tracks_path: str | Path, out: str | Path, at=None,
                 vehicles=None, fmt: str | None = None, location: str | None = None, bf16: bool = False,
                 lane_map: str | Path | None = None, frame: str = "source", top_k: int | None = None,
                 point_only: bool = False, device: str = "cpu") -> PredictionResult:
    """Read a track file with the data layer, predict, write ``out`` (.json or .parquet). ``lane_map``: a
    map file to read instead of the run's own; the rest as ``Predictor.predict``."""
    out = Path(out)
    if out.suffix not in (".json", ".parquet"):
        raise InputError(out, "output must end in .json or .parquet")
    predictor = Predictor.from_checkpoint(checkpoint, bf16=bf16, lane_map=lane_map, device=device)
    table = read_tracks([Path(tracks_path)], fmt=fmt, location=location)
    result = predictor.predict(table, at=at, vehicles=vehicles, frame=frame, top_k=top_k, point_only=point_only)
    result.write(out)
    log.debug("wrote %d prediction(s) × %d mode(s) to %s", len(result), result.probs.shape[1], out)
    return result
