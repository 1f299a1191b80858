"""Prediction for users: a trained model applied to a track table (or any file the data layer reads).

``Predictor.from_checkpoint(path).predict(tracks, at=None, vehicles=None)`` returns, for every
(vehicle, frame) asked for, the mixture the model predicts over the next 5 s: the modes (lateral ×
longitudinal maneuver), their probabilities, the means and the covariances of the position, in
Cartesian metres (absolute, in the recording's frame: the ego's position at t added back; and
relative to that position). Every vehicle of a frame goes through the model in one batched call.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from trajpool.constants import FUT_LEN, HIST_FRAMES, LAT_NAMES, LON_NAMES, MODEL_DT
from trajpool.data.batch import BatchAssembler
from trajpool.data.cleaning import clean
from trajpool.data.dataset import Dataset
from trajpool.data.lanes import LaneMap
from trajpool.data.readers import read_tracks
from trajpool.data.tracks import COLUMNS, RecordingInfo, TrackTable, lane_roles_for, normalise_location
from trajpool.errors import InputError, TrajpoolError
from trajpool.evaluate.evaluate import predictions
from trajpool.features import FeatureConfig
from trajpool.io import atomic_path, write_json_atomic
from trajpool.train.run import load_ensemble, open_run

if TYPE_CHECKING:
    from trajpool.models.protocol import PredictingModule, TrajectoryPredictor

log = logging.getLogger(__name__)

TRAJPOOL_REQUIRED = ("vehicle", "frame", "x", "y", "lane")
DEFAULTS = {"recording": 0, "accel": 0.0, "length": 4.5, "width": 1.8, "vclass": 2}


def load_inference_model(path: str | Path) -> tuple[TrajectoryPredictor, dict[str, Any], Path]:
    """(model in eval mode, feature settings, checkpoint file) of a run folder (its ``best.pt``) or a
    checkpoint: ``trajpool.train.run.open_run``, which refuses settings that do not fit the model."""
    run = open_run(path)
    return run.model, asdict(run.features), run.checkpoint


def as_track_table(tracks: Any, location: str | None = None) -> TrackTable:
    """A ``TrackTable`` from a TrackTable, a pandas DataFrame or a dict of NumPy arrays (SI units).

    Required columns: vehicle, frame, x, y (m), lane; optional: recording, speed (m/s; estimated from
    the displacement when absent), accel, length, width, vclass. A table without recordings gets one
    recording per distinct ``recording`` value, with ``location``'s lane roles.
    """
    if isinstance(tracks, TrackTable):
        return tracks
    if hasattr(tracks, "to_dict") and hasattr(tracks, "columns"):  # pandas DataFrame
        cols = {str(c): tracks[c].to_numpy() for c in tracks.columns}
    elif isinstance(tracks, Mapping):
        cols = {str(k): np.asarray(v) for k, v in tracks.items()}
    else:
        raise TypeError(f"tracks must be a TrackTable, a pandas DataFrame or a dict of arrays, "
                        f"not {type(tracks).__name__}")
    missing = [c for c in TRAJPOOL_REQUIRED if c not in cols]
    if missing:
        raise InputError("<tracks>", f"missing column(s) {', '.join(missing)}; expected the track-table "
                                     f"columns {', '.join(COLUMNS)}")
    n = len(cols["frame"])
    for name, value in DEFAULTS.items():
        if name not in cols:
            cols[name] = np.full(n, value)
    for name in COLUMNS:
        if name != "speed" and len(cols[name]) != n:
            raise InputError("<tracks>", f"column {name} has {len(cols[name])} rows, frame has {n}")
    order = np.lexsort((cols["frame"], cols["vehicle"], cols["recording"]))
    cols = {k: np.asarray(v)[order] for k, v in cols.items() if k in COLUMNS}
    if "speed" not in cols:
        cols["speed"] = _speed_from_positions(cols)
    recs = np.unique(cols["recording"])
    recordings = [RecordingInfo(name=f"recording-{int(r)}", source="<memory>", location=normalise_location(location),
                                lane_roles=lane_roles_for(location)) for r in recs]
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
    """Predictions for N (vehicle, frame) pairs with M modes over 25 steps (0.2 s … 5 s), metres."""

    model: str
    recording: list[str]  # (N,) recording names
    vehicle: np.ndarray  # (N,) int64
    frame: np.ndarray  # (N,) int64, the prediction time t
    origin: np.ndarray  # (N, 2) ego position (x, y) at t, m, recording frame
    probs: np.ndarray  # (N, M) mode probabilities
    mean_rel: np.ndarray  # (N, M, 25, 2) position means relative to the origin, m
    cov: np.ndarray  # (N, M, 25, 2, 2) position covariances, m²

    @property
    def mean(self) -> np.ndarray:
        """(N, M, 25, 2) absolute position means in the recording's frame, m."""
        return self.mean_rel + self.origin[:, None, None, :]

    @property
    def times_s(self) -> np.ndarray:
        return MODEL_DT * np.arange(1, FUT_LEN + 1)

    def __len__(self) -> int:
        return len(self.vehicle)

    def mode_names(self) -> list[tuple[str, str]]:
        m = self.probs.shape[1]
        if m == 1:
            return [("all", "all")]
        return [(LAT_NAMES[k // 3], LON_NAMES[k % 3]) for k in range(m)]

    def to_json(self) -> dict[str, Any]:
        """One JSON object: per (vehicle, frame) the modes, most probable first."""
        names = self.mode_names()
        mean = self.mean
        preds = []
        for i in range(len(self)):
            modes = []
            for m in np.argsort(-self.probs[i], kind="stable"):
                modes.append({"mode": int(m), "lat": names[m][0], "lon": names[m][1],
                              "probability": float(self.probs[i, m]),
                              "mean": np.round(mean[i, m], 4).tolist(),
                              "mean_rel": np.round(self.mean_rel[i, m], 4).tolist(),
                              "cov": np.round(self.cov[i, m], 5).tolist()})
            preds.append({"recording": self.recording[i], "vehicle": int(self.vehicle[i]),
                          "frame": int(self.frame[i]), "origin": np.round(self.origin[i], 4).tolist(),
                          "modes": modes})
        return {"model": self.model, "units": {"position": "m", "covariance": "m^2", "time": "s"},
                "axes": "x lateral (right of travel), y longitudinal (direction of travel)",
                "times_s": np.round(self.times_s, 3).tolist(), "predictions": preds}

    def to_columns(self) -> dict[str, np.ndarray]:
        """Long format, one row per (vehicle, frame, mode, step): the parquet / DataFrame layout."""
        n, m, t = self.mean_rel.shape[:3]
        names = self.mode_names()
        rep = lambda a: np.repeat(np.asarray(a), m * t)  # noqa: E731 - per-sample value on each row
        mode = np.tile(np.repeat(np.arange(m), t), n)
        mean, rel = self.mean.reshape(-1, 2), self.mean_rel.reshape(-1, 2)
        cov = self.cov.reshape(-1, 2, 2)
        return {
            "recording": rep(self.recording), "vehicle": rep(self.vehicle), "frame": rep(self.frame),
            "mode": mode, "lat": np.array([names[k][0] for k in mode]), "lon": np.array([names[k][1] for k in mode]),
            "probability": np.repeat(self.probs.reshape(-1), t), "step": np.tile(np.arange(1, t + 1), n * m),
            "t_s": np.tile(self.times_s, n * m), "x": mean[:, 0], "y": mean[:, 1], "dx": rel[:, 0], "dy": rel[:, 1],
            "var_x": cov[:, 0, 0], "cov_xy": cov[:, 0, 1], "var_y": cov[:, 1, 1],
        }

    def write(self, path: str | Path) -> Path:
        """``.json`` (nested) or ``.parquet`` (long format), written atomically."""
        path = Path(path)
        if path.suffix == ".json":
            write_json_atomic(path, self.to_json())
        elif path.suffix == ".parquet":
            table = pa.table(self.to_columns())
            table = table.replace_schema_metadata({"model": self.model, "units": "m, m^2, s"})
            with atomic_path(path) as tmp:
                pq.write_table(table, tmp)
        else:
            raise InputError(path, "output must end in .json or .parquet")
        return path


class Predictor:
    """A trained model plus the feature settings it was trained with."""

    def __init__(self, model: PredictingModule, features: Mapping[str, Any], batch_size: int = 1024,
                 bf16: bool = False, lane_map: LaneMap | None = None):
        """``bf16``: run the network under CPU bfloat16 autocast (AMX/AVX-512-BF16 CPUs): 2–3× lower
        latency for 64 agents × 9 modes on the 2-core dev CPU (``benchmarks/run.py``). Measured with a
        trained Polar-Vr on 177 vehicles: the most probable mode's means within 5 cm of float32, but
        3 % of the (vehicle, mode) pairs — unlikely maneuvers, p ≈ 0.01 — off by 0.5–9 m. Off by default.
        ``lane_map``: the map a model with the lane context reads (``from_checkpoint``: the run's); such a
        model without one is refused, since its input at t would otherwise be made up."""
        self.model = model.eval()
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
                        bf16: bool = False, lane_map: str | Path | LaneMap | None = None) -> "Predictor":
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
                   lane_map=chosen if chosen is not None else run.lane_map)

    def predict(self, tracks: Any, at: int | Sequence[int] | None = None,
                vehicles: Sequence[int] | None = None, location: str | None = None) -> PredictionResult:
        """Predict ``vehicles`` (default: all present) at frames ``at`` (default: each recording's last frame).

        ``tracks``: a TrackTable, a pandas DataFrame or a dict of arrays (see ``as_track_table``). A vehicle
        needs 3 s of history at t; pairs without it are skipped with a warning.
        """
        table, report = clean(as_track_table(tracks, location))
        log.debug("cleaning: %s", report)
        triples = self._samples(table, at, vehicles)
        if not len(triples):
            raise InputError("<tracks>", "no vehicle with 3 s of history at the requested frame(s)"
                             + (f" {sorted(np.atleast_1d(at).tolist())}" if at is not None else ""))
        dataset = Dataset.from_tracks(table, samples=triples, lane_map=self.lane_map)
        assembler = BatchAssembler(dataset, FeatureConfig.from_mapping(self.features))
        out: dict[str, list[np.ndarray]] = {k: [] for k in ("probs", "mean_rel", "cov")}
        for _, _, pred in predictions(self.model, assembler, np.arange(dataset.num_samples), batch_size=self.batch_size,
                                      cpu_bf16=self.bf16):  # every vehicle of a chunk in one call
            out["probs"].append(pred.log_weights.double().softmax(-1).numpy())
            out["mean_rel"].append(pred.mean_xy.double().numpy())
            out["cov"].append(pred.cov_xy.double().numpy())
        keys = dataset.sample_keys()
        rows = np.asarray(dataset.samples["row"])
        origin = np.stack((np.asarray(dataset.tracks["x"])[rows], np.asarray(dataset.tracks["y"])[rows]), axis=1)
        names = [r.name for r in table.recordings]
        return PredictionResult(
            # any module that returns a Prediction may predict (a wrapper, a stand-in): not all have a name
            model=str(getattr(self.model, "name", type(self.model).__name__)),
            recording=[names[int(r)] for r in keys["recording"]],
            vehicle=np.asarray(keys["vehicle"], np.int64), frame=np.asarray(keys["frame"], np.int64),
            origin=origin.astype(np.float64), **{k: np.concatenate(v) for k, v in out.items()})

    @staticmethod
    def _samples(table: TrackTable, at, vehicles) -> np.ndarray:
        """(P, 3) (recording, vehicle, frame) asked for that have 3 s of history (rows t−30 … t exist).

        ``at`` None means the last frame of each recording.
        """
        if at is None:
            last = np.zeros(len(table.recordings), np.int64)
            np.maximum.at(last, table.recording.astype(np.int64), table.frame)
            rows = table.frame == last[table.recording]
        else:
            rows = np.isin(table.frame, np.atleast_1d(np.asarray(at, dtype=np.int64)))
        if vehicles is not None:
            rows &= np.isin(table.vehicle, np.asarray(vehicles, dtype=np.int64))
        pos = np.flatnonzero(rows)
        back = pos - HIST_FRAMES
        ok = back >= 0
        b = back[ok]
        ok[ok] = ((table.recording[b] == table.recording[pos[ok]]) & (table.vehicle[b] == table.vehicle[pos[ok]])
                  & (table.frame[b] == table.frame[pos[ok]] - HIST_FRAMES))  # sorted, unique ⇒ consecutive
        if vehicles is not None:
            missing = sorted(set(np.asarray(vehicles).tolist()) - set(table.vehicle[pos[ok]].tolist()))
            if missing:
                log.warning("skipped vehicle(s) %s: absent or without 3 s of history at the frame(s) asked for",
                            missing)
        sel = pos[ok]
        return np.stack((table.recording[sel].astype(np.int64), table.vehicle[sel], table.frame[sel]), axis=1)


def predict_file(checkpoint: str | Path | Sequence[str | Path], tracks_path: str | Path, out: str | Path, at=None,
                 vehicles=None, fmt: str | None = None, location: str | None = None,
                 bf16: bool = False, lane_map: str | Path | None = None) -> PredictionResult:
    """Read a track file with the data layer, predict, write ``out`` (.json or .parquet). ``lane_map``: a
    map file to read instead of the run's own."""
    out = Path(out)
    if out.suffix not in (".json", ".parquet"):
        raise InputError(out, "output must end in .json or .parquet")
    predictor = Predictor.from_checkpoint(checkpoint, bf16=bf16, lane_map=lane_map)
    table = read_tracks([Path(tracks_path)], fmt=fmt, location=location)
    result = predictor.predict(table, at=at, vehicles=vehicles)
    result.write(out)
    log.debug("wrote %d prediction(s) × %d mode(s) to %s", len(result), result.probs.shape[1], out)
    return result
