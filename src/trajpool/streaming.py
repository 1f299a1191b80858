"""Online prediction: frames of detections pushed one at a time, every vehicle with 3 s of history predicted at once.

``StreamingPredictor(predictor, units="ft").push(frame, ids, x, y, speed=None, lane=None)`` takes one frame
of a live recording (a sensor's tracker, a recorder still writing a file: ``trajpool predict --follow``) and
returns what ``Predictor.predict`` returns for that frame, a ``PredictionResult`` of every vehicle present
with a full history, in one batched pass.

Why a buffer and not a growing table: a recording runs for hours, and a prediction at t reads only the
last seconds of each vehicle. Each vehicle's rows live in a ring of ``WINDOW_FRAMES`` preallocated slots
(NumPy arrays, one row per vehicle, grown only when more vehicles are present at once than ever before),
and a vehicle not seen for ``forget_after_s`` gives its row back; memory does not grow with the
recording's length.

Why 5.4 s and not the 3 s the models read (docs/reference.md §3): the inputs at t are built by the
offline path itself (``Predictor.predict_rows``: cleaning, speeds, headings, neighbours, lane context,
batch assembly), on the rows held, and they equal the offline inputs on the whole recording only when
every row they depend on is held: the speed fitted to the positions at the oldest history point t−30
reads back to t−49 (``data/speeds.py``), its heading to t−40 (``data/heading.py``), and a gap of up to
``MAX_GAP`` frames before t−49 is filled from the row before it (``data/cleaning.py``): t−53.

What the offline path reads from the whole table and a stream cannot hold is kept as a running summary:
the speed column's jitter (``data/speeds.py``), which chooses between the recorded speed and the one
fitted to the positions, is the median of a histogram of every second difference seen (bins of 1 mm/s);
and pushes in a source's units are checked once (``readers/units.py``), on the 3 s of rows held at the
first frame that has them. Where speed is not pushed it is the displacement since the vehicle's previous
row, as ``as_track_table`` derives it; where lane is not pushed it comes from ``lane_markings``, as the
highD reader derives it. Two differences remain (docs/predictions.md, "Streaming"): without pushed speeds,
the first row of a vehicle forgotten and back takes the speed of its next row, where the offline path
differences across the gap; and a vehicle that has stood still (moved less than 0.5 m/s over 1 s,
``data/heading.py``) from before t−43 up to one of its history points holds the heading of a row held
(π/2, along the road, when none moved), where the offline path holds that of its last moving row, however
long ago.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from trajpool.constants import HIST_FRAMES, RAW_RATE_HZ
from trajpool.data import labels as lab
from trajpool.data.build import PrepareConfig
from trajpool.data.cleaning import MAX_GAP, clean
from trajpool.data.readers._ngsim import table_from_ngsim
from trajpool.data.readers.highd import lane_from_lateral
from trajpool.data.readers.ngsim_text import parse_ngsim_text
from trajpool.data.readers.units import check_units
from trajpool.data.speeds import SPEED_SOURCES, resolve_speed_sources
from trajpool.data.speeds import WINDOW as SPEED_WINDOW
from trajpool.data.tracks import (
    LENGTH_UNITS,
    TRAJPOOL_AXES,
    RecordingInfo,
    SourceFrame,
    TrackTable,
    lane_roles_for,
    normalise_location,
)
from trajpool.errors import InputError
from trajpool.predict import DEFAULTS, FRAMES, PredictionResult, Predictor, _speed_from_positions

log = logging.getLogger(__name__)

# Frames held per vehicle, t−53 … t (module docstring): 3 s of history, the 1.9 s the positions' speed
# fit of the oldest history point reads, and the row before the longest gap cleaning fills.
WINDOW_FRAMES = HIST_FRAMES + (SPEED_WINDOW - 1) + (MAX_GAP + 1) + 1
JITTER_BIN = 1e-3  # m/s: the resolution of the running median of the speed's second difference
JITTER_BINS = 10_000  # 0 … 10 m/s, then one overflow bin (far above data/speeds.py's 0.5 m/s limit)
INPUTS = ("source", "trajpool")  # what the pushed numbers are in
_FLOATS = ("x", "y", "speed", "accel", "length", "width")
_EMPTY = -(2**62)  # the frame of a slot that holds no row


class StreamingPredictor:
    """``push`` one frame of detections, get the predictions of every vehicle present with 3 s of history.

    ``predictor``: a ``Predictor``, or a run folder / checkpoint / several runs (their ensemble).
    ``inputs``: "source" — the pushed positions, speeds and sizes are in the source frame's units and axes
    (``source_frame``, or ``units`` "m"/"ft" for a table's own axes, as ``Predictor.predict`` takes a
    DataFrame) and frames are its frame numbers, which must be 10 Hz; "trajpool" — metres, x lateral, y
    along travel, 10 Hz frames, as the readers return rows. ``frame``: the coordinates of the results,
    "source" or "trajpool" (``Predictor.predict``'s ``frame``). ``recording``: the recording's name,
    location and lane roles (its road keys the lane map a model with the lane context reads), else one
    made from ``location``. ``forget_after_s``: a vehicle not pushed for this long is forgotten (at least
    0.4 s: a shorter gap is filled by cleaning, so a vehicle back from it is the same track). ``capacity``:
    the vehicles held at first (doubled when more are present at once). ``vehicles``: predict only these
    (every vehicle is still held: they are the neighbours). ``lane_markings``: the lateral positions
    (trajpool's x, m) of the lane markings, median first, for pushes without lanes. ``speed_source``:
    ``PrepareConfig.speed_source`` ("auto": chosen from the running jitter).
    """

    def __init__(self, predictor: Predictor | str | Path | Sequence[str | Path], *, units: str | None = None,
                 source_frame: SourceFrame | None = None, recording: RecordingInfo | None = None,
                 location: str | None = None, inputs: str = "source", frame: str = "source",
                 forget_after_s: float = 1.0, capacity: int = 128, top_k: int | None = None, point_only: bool = False,
                 vehicles: Sequence[int] | None = None, lane_markings: Sequence[float] | None = None,
                 speed_source: str = "auto") -> None:
        self.predictor = predictor if isinstance(predictor, Predictor) else Predictor.from_checkpoint(predictor)
        if inputs not in INPUTS:
            raise InputError("inputs", f"expected one of {', '.join(INPUTS)}, got {inputs!r}")
        if frame not in FRAMES:
            raise InputError("frame", f"expected one of {', '.join(FRAMES)}, got {frame!r}")
        if top_k is not None and top_k < 1:
            raise InputError("top_k", f"expected at least 1 mode, got {top_k}")
        if speed_source not in SPEED_SOURCES:
            raise InputError("speed_source", f"expected one of {', '.join(SPEED_SOURCES)}, got {speed_source!r}")
        forget = round(forget_after_s * RAW_RATE_HZ)
        if forget < MAX_GAP + 1:
            raise InputError("forget_after_s", f"{forget_after_s:g} s: at least {(MAX_GAP + 1) / RAW_RATE_HZ:g} s "
                                               f"(cleaning fills gaps of {MAX_GAP} frames: a vehicle back from "
                                               "one is the same track)")
        self.source_frame = self._source_frame(units, source_frame, recording, inputs)
        if self.source_frame.frame_step != 1.0:
            raise InputError("source_frame", f"frame numbers at {self.source_frame.frame_rate:g} Hz: a stream is "
                                             "pushed at 10 Hz (resample it first)")
        info = recording or RecordingInfo(name="stream", source="<stream>", location=normalise_location(location),
                                          lane_roles=lane_roles_for(location))
        self.recording = RecordingInfo(info.name, info.source, info.location, info.lane_roles, RAW_RATE_HZ,
                                       {**info.extra, "source_frame": self.source_frame.to_json()})
        self.inputs, self.frame, self.top_k, self.point_only = inputs, frame, top_k, point_only
        self.vehicles = None if vehicles is None else [int(v) for v in vehicles]
        self.forget_frames = forget
        self.lane_markings = None if lane_markings is None else np.sort(np.asarray(lane_markings, np.float64))
        self.speed_source = speed_source
        self._configs = {"recorded": PrepareConfig(speed_source="recorded"),
                         "positions": PrepareConfig(speed_source="positions")}
        self._jitter_counts = np.zeros(JITTER_BINS + 1, np.int64)
        self._slot: dict[int, int] = {}  # vehicle id → its row in the buffers (the vehicles held)
        self._k: int | None = None  # the last 10 Hz frame pushed
        self._units_checked = False
        self._first_k: int | None = None
        self._allocate(max(int(capacity), 1))

    # ---------------------------------------------------------------- state

    @staticmethod
    def _source_frame(units: str | None, given: SourceFrame | None, recording: RecordingInfo | None,
                      inputs: str) -> SourceFrame:
        """Where results in "source" coordinates are given: ``given``, the recording's, else a table's own
        axes in ``units``; for rows pushed in metres without either, trajpool's own (as a recording without
        one has: ``RecordingInfo.source_frame``)."""
        if given is None and recording is not None and isinstance(recording.extra.get("source_frame"), dict):
            given = recording.source_frame()
        if given is None and inputs == "trajpool" and units is None:
            given = SourceFrame()
        if given is not None:
            if units is not None and units != given.units:
                raise InputError("units", f"units={units!r}, but the source frame is in {given.units}")
            return given
        if units not in LENGTH_UNITS:
            raise InputError("units", f"{'no units given' if units is None else f'units={units!r}'}: a stream must "
                                      "state them, units='m' (x, y, length, width in m, speed in m/s, accel in m/s²) "
                                      "or units='ft' (feet, ft/s, ft/s², as NGSIM), or give its source_frame")
        return SourceFrame(units=units, axes=f"as given: {TRAJPOOL_AXES}")

    def _allocate(self, capacity: int) -> None:
        """The buffers for ``capacity`` vehicles × ``WINDOW_FRAMES`` frames (the held rows copied over)."""
        old = getattr(self, "_buffers", None)
        w = WINDOW_FRAMES
        new: dict[str, np.ndarray] = {**{c: np.zeros((capacity, w)) for c in _FLOATS},
               "lane": np.zeros((capacity, w), np.int16), "vclass": np.zeros((capacity, w), np.int8),
               "row_frame": np.full((capacity, w), _EMPTY, np.int64),  # the frame each slot holds
               "id": np.zeros(capacity, np.int64), "used": np.zeros(capacity, bool),
               "last_k": np.full(capacity, _EMPTY, np.int64),  # the vehicle's latest frame pushed
               "last_xy": np.zeros((capacity, 2)),  # its position there (the derived speed's previous row)
               "first_pending": np.zeros(capacity, bool),  # its first row waits for the next row's speed
               "counted_to": np.full(capacity, _EMPTY, np.int64)}  # its jitter counted up to this frame
        if old is not None:
            n = len(old["id"])
            for name, a in new.items():
                a[:n] = old[name]
        self._buffers = new

    @property
    def capacity(self) -> int:
        """Vehicles the buffers hold room for."""
        return len(self._buffers["id"])

    @property
    def held(self) -> list[int]:
        """The vehicle ids held now (seen within ``forget_after_s``), ascending."""
        return sorted(self._slot)

    @property
    def nbytes(self) -> int:
        """Bytes of the buffers (the running jitter histogram included)."""
        return sum(a.nbytes for a in self._buffers.values()) + self._jitter_counts.nbytes

    def buffer_shapes(self) -> dict[str, tuple[int, ...]]:
        """Every buffer's shape: what bounds the memory (tests assert it stays put over a long replay)."""
        return {**{k: a.shape for k, a in self._buffers.items()}, "jitter_counts": self._jitter_counts.shape}

    @property
    def jitter(self) -> float:
        """m/s: 1.4826 × the median |second difference| of the speed over every track seen (data/speeds.py
        ``speed_jitter``), to ``JITTER_BIN``; NaN before three successive rows of one track."""
        counts = self._jitter_counts
        total = int(counts.sum())
        if total == 0:
            return float("nan")
        b = int(np.searchsorted(np.cumsum(counts), total / 2.0))
        return float("inf") if b >= JITTER_BINS else 1.4826 * (b + 0.5) * JITTER_BIN

    def current_speed_source(self) -> str:
        """"recorded" or "positions": ``speed_source`` resolved (``resolve_speed_sources``) for the jitter so far."""
        return resolve_speed_sources(self.speed_source, np.array([self.jitter]))[0]

    # ---------------------------------------------------------------- one frame

    def push(self, frame: int, ids: Any, x: Any, y: Any, speed: Any = None, lane: Any = None, *, accel: Any = None,
             length: Any = None, width: Any = None, vclass: Any = None) -> PredictionResult:
        """One frame's detections (arrays of one value per vehicle; a size or class may be one number for all)
        → the predictions at this frame of every vehicle present with 3 s of history (an empty result
        before any has), in ``frame`` coordinates; ``skipped`` names the others present, with why.

        Units and axes as ``inputs`` says: "source" — the source frame's (NGSIM: Local_X, Local_Y in ft,
        v_Vel ft/s, Frame_ID), "trajpool" — metres, x lateral, y along travel. ``speed`` (along travel; the
        displacement since the vehicle's previous row when None), ``lane`` (from ``lane_markings`` when
        None), ``accel`` (0), ``length`` / ``width`` (4.5 m / 1.8 m), ``vclass`` (2). Frames must go up; a
        frame may be skipped (its vehicles then have a gap)."""
        k = self._ten_hz(frame)
        ids = np.asarray(ids)
        if ids.ndim != 1:
            raise InputError("ids", f"expected one id per vehicle (a 1-D array), got shape {ids.shape}")
        if len(ids) and not np.all(np.isfinite(ids.astype(np.float64)) & (ids.astype(np.float64) == np.rint(ids))):
            raise InputError("ids", "vehicle ids must be integers")
        ids = ids.astype(np.int64)
        cols = self._columns(len(ids), x, y, speed, lane, accel, length, width, vclass)
        first = self._first_of_each(ids, cols, frame)
        ids, cols = ids[first], {c: v[first] for c, v in cols.items()}
        slots = self._slots(ids)
        if speed is None:
            cols["speed"] = self._derived_speed(slots, k, cols["x"], cols["y"])
        self._write(slots, k, cols)
        self._forget(k)
        self._k = k
        self._first_k = k if self._first_k is None else self._first_k
        raw, order = self._held_rows(k)
        cleaned, _ = clean(raw)
        if self.speed_source == "auto":
            self._count_jitter(cleaned, order)
        if self.inputs == "source" and not self._units_checked and k - self._first_k >= HIST_FRAMES:
            self._check_units(raw, given={"x", "y", "lane"} | {c for c, v in (("speed", speed), ("length", length),
                                                                             ("width", width)) if v is not None})
        at = int(round(float(self.source_frame.frames(k)))) if self.frame == "source" else k
        result = self.predictor.predict_rows(raw, at, self.vehicles, frame=self.frame, top_k=self.top_k,
                                             point_only=self.point_only, cleaned=cleaned,
                                             config=self._configs[self.current_speed_source()], refuse_empty=False,
                                             log_skips=False)
        if self.vehicles is not None:  # a vehicle not seen yet is no news in a stream
            result.skipped[:] = [s for s in result.skipped if s["reason"] != "not_in_file"]
        return result

    def _ten_hz(self, frame: int) -> int:
        """The 10 Hz frame of a pushed frame number (``inputs``'s numbers), after the last one pushed."""
        f = float(frame)
        k_f = (f - self.source_frame.frame_offset) / self.source_frame.frame_step if self.inputs == "source" else f
        if not np.isfinite(k_f) or k_f != round(k_f):
            raise InputError("frame", f"frame {frame!r} is not a whole 10 Hz frame number")
        k = int(round(k_f))
        if self._k is not None and k <= self._k:
            raise InputError("frame", f"frame {frame} pushed after frame {self._last_pushed():g}: push each frame "
                                      "once, in order")
        return k

    def _last_pushed(self) -> float:
        assert self._k is not None
        return float(self.source_frame.frames(self._k)) if self.inputs == "source" else float(self._k)

    def _columns(self, n: int, x: Any, y: Any, speed: Any, lane: Any, accel: Any, length: Any, width: Any,
                 vclass: Any) -> dict[str, np.ndarray]:
        """The pushed values as track-table columns (SI, trajpool's axes), ``n`` rows."""
        def column(name: str, value: Any, default: float | None = None) -> np.ndarray:
            a = np.asarray(default if value is None else value, np.float64)
            if a.ndim == 0:
                return np.full(n, float(a))
            if a.shape != (n,):
                raise InputError(name, f"{a.shape[0] if a.ndim == 1 else a.shape} values for {n} vehicle(s)")
            return a

        xy = np.stack((column("x", x), column("y", y)), axis=1)
        scalars = {c: column(c, v) for c, v in (("speed", speed), ("accel", accel), ("length", length),
                                               ("width", width)) if v is not None}
        if self.inputs == "source":
            sf = self.source_frame
            xy = (xy - np.asarray(sf.offset)) / sf.scale
            if not np.array_equal(np.asarray(sf.rotation), np.eye(2)):
                xy = xy @ np.asarray(sf.rotation, np.float64)  # p = Rᵀ (source − offset) / scale, as rows
            scalars = {c: v / sf.scale for c, v in scalars.items()}
        cols = {"x": xy[:, 0], "y": xy[:, 1], "accel": scalars.get("accel", np.full(n, DEFAULTS["accel"])),
                "length": scalars.get("length", np.full(n, DEFAULTS["length"])),
                "width": scalars.get("width", np.full(n, DEFAULTS["width"])),
                "vclass": column("vclass", vclass, DEFAULTS["vclass"])}
        if "speed" in scalars:
            cols["speed"] = scalars["speed"]
        if lane is None:
            if self.lane_markings is None:
                raise InputError("lane", "no lanes pushed and no lane_markings given: every row needs its lane "
                                         "(cleaning drops a row without one; the grid and the lane context read it)")
            m = self.lane_markings
            cols["lane"] = lane_from_lateral(cols["x"] - m[0], m - m[0]).astype(np.float64)
        else:
            cols["lane"] = column("lane", lane)
        # as the NGSIM readers guard their integer columns: a lane that is no number becomes 0 (cleaning drops it)
        cols["lane"] = np.where(np.isfinite(cols["lane"]) & (np.abs(cols["lane"]) < 30000), cols["lane"], 0)
        cols["vclass"] = np.where(np.isfinite(cols["vclass"]) & (np.abs(cols["vclass"]) < 100), cols["vclass"], 0)
        return cols

    @staticmethod
    def _first_of_each(ids: np.ndarray, cols: dict[str, np.ndarray], frame: int) -> np.ndarray:
        """Indices of each id's first detection (cleaning keeps the first of duplicate rows); a warning
        names conflicting duplicates."""
        _, first = np.unique(ids, return_index=True)
        if len(first) < len(ids):
            dup = np.setdiff1d(np.arange(len(ids)), first)
            keep = first[np.searchsorted(ids[first], ids[dup])]
            differ = [int(ids[d]) for d, f in zip(dup, keep)
                      if any(not np.array_equal(v[d], v[f], equal_nan=True) for v in cols.values())]
            if differ:
                log.warning("frame %s: vehicle(s) %s detected twice with different values: the first kept", frame,
                            ", ".join(map(str, sorted(set(differ))[:10])))
        return first

    def _slots(self, ids: np.ndarray) -> np.ndarray:
        """Each id's buffer row; a vehicle not held gets a free one (the buffers double when none is left)."""
        b = self._buffers
        slots = np.array([self._slot.get(int(v), -1) for v in ids.tolist()], np.int64)
        new = np.flatnonzero(slots < 0)
        if len(new):
            free = np.flatnonzero(~b["used"])
            if len(free) < len(new):
                capacity = self.capacity
                while capacity - int(b["used"].sum()) < len(new):
                    capacity *= 2
                log.info("streaming: %d vehicles at once, buffers grown to %d", len(self._slot) + len(new), capacity)
                self._allocate(capacity)
                b = self._buffers
                free = np.flatnonzero(~b["used"])
            take = free[: len(new)]
            slots[new] = take
            b["used"][take], b["id"][take] = True, ids[new]
            b["row_frame"][take] = _EMPTY
            b["last_k"][take], b["counted_to"][take], b["first_pending"][take] = _EMPTY, _EMPTY, False
            self._slot.update(zip(ids[new].tolist(), take.tolist()))
        return slots

    def _derived_speed(self, slots: np.ndarray, k: int, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """m/s from the displacement since each vehicle's previous row (``predict._speed_from_positions``);
        a vehicle's first row takes its second row's, written back when that row comes."""
        b = self._buffers
        prev = b["last_k"][slots]
        seen = prev != _EMPTY
        dt = (k - prev[seen]) / RAW_RATE_HZ
        speed = np.zeros(len(slots))
        speed[seen] = np.hypot(x[seen] - b["last_xy"][slots[seen], 0], y[seen] - b["last_xy"][slots[seen], 1]) / dt
        back = seen & b["first_pending"][slots]
        if back.any():
            s = slots[back]
            col = b["last_k"][s] % WINDOW_FRAMES
            b["speed"][s, col] = speed[back]
        b["first_pending"][slots] = ~seen
        return speed

    def _write(self, slots: np.ndarray, k: int, cols: dict[str, np.ndarray]) -> None:
        b = self._buffers
        col = k % WINDOW_FRAMES
        for name in (*_FLOATS, "lane", "vclass"):
            b[name][slots, col] = cols[name]
        b["row_frame"][slots, col] = k
        b["last_k"][slots] = k
        b["last_xy"][slots, 0], b["last_xy"][slots, 1] = cols["x"], cols["y"]

    def _forget(self, k: int) -> None:
        """Give back the rows of the vehicles not pushed for ``forget_after_s``."""
        b = self._buffers
        gone = np.flatnonzero(b["used"] & (k - b["last_k"] > self.forget_frames))
        if len(gone):
            b["used"][gone] = False
            for v in b["id"][gone].tolist():
                del self._slot[v]

    def _held_rows(self, k: int) -> tuple[TrackTable, np.ndarray]:
        """The rows held, t−53 … t, as a raw track table sorted by (vehicle, frame); and the buffer rows of
        the held vehicles in id order."""
        b = self._buffers
        held = np.flatnonzero(b["used"])
        held = held[np.argsort(b["id"][held], kind="stable")]
        frames = np.arange(k - WINDOW_FRAMES + 1, k + 1)
        cols = frames % WINDOW_FRAMES
        grid = np.ix_(held, cols)
        present = b["row_frame"][grid] == frames  # (vehicles, frames), frames ascending
        out = {name: b[name][grid][present] for name in (*_FLOATS, "lane", "vclass")}
        out["vehicle"] = np.broadcast_to(b["id"][held][:, None], present.shape)[present]
        out["frame"] = np.broadcast_to(frames, present.shape)[present]
        out["recording"] = np.zeros(len(out["frame"]), np.int32)
        return TrackTable.from_columns(out, [self.recording]), held

    def _count_jitter(self, cleaned: TrackTable, held: np.ndarray) -> None:
        """Add to the running histogram every second difference of the speed over three successive rows of
        one cleaned track that was not there at an earlier push (``speed_jitter``'s triples, each once)."""
        if len(cleaned) < 3:
            return
        b = self._buffers
        slot = held[np.searchsorted(b["id"][held], cleaned.vehicle)]
        idx = lab.track_index(cleaned.recording, cleaned.vehicle, cleaned.frame)
        v = np.asarray(cleaned.speed, np.float64)
        d2 = np.abs(v[2:] - 2 * v[1:-1] + v[:-2])
        new = (idx.track[2:] == idx.track[:-2]) & (cleaned.frame[2:] > b["counted_to"][slot[2:]]) & np.isfinite(d2)
        if new.any():
            np.add.at(self._jitter_counts, np.minimum((d2[new] / JITTER_BIN).astype(np.int64), JITTER_BINS), 1)
        np.maximum.at(b["counted_to"], slot, cleaned.frame)

    def _check_units(self, raw: TrackTable, given: set[str]) -> None:
        """``readers/units.py``'s checks, once, on the rows held (3 s of them): the stream's units are
        those of its first rows."""
        self._units_checked = True
        cols = raw.columns()
        check_units(cols, given, self.source_frame.units if self.inputs == "source" else "m",
                    _speed_from_positions(cols), self.recording.source)


# ---------------------------------------------------------------- a file still being written (predict --follow)


class GrowingFile:
    """The lines of a file another process is still writing (a recorder): ``read()`` gives the bytes of the
    lines completed since the last call; a half-written last line waits for its newline. A file that does
    not exist yet is waited for (read gives nothing until it appears)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file: Any = None
        self._partial = b""

    def read(self) -> bytes:
        if self._file is None:
            try:
                self._file = open(self.path, "rb")
            except FileNotFoundError:
                return b""
        chunk = self._file.read()
        if not chunk:
            return b""
        data = self._partial + chunk
        end = data.rfind(b"\n") + 1
        self._partial = data[end:]
        return data[:end]

    @property
    def partial(self) -> bytes:
        """The last line's bytes so far (no newline yet)."""
        return self._partial

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


class NgsimFrames:
    """NGSIM text lines, as a recorder writes them frame after frame, into complete frames of track-table
    columns (SI, trajpool's axes: the reader's own conversion, ``_ngsim.table_from_ngsim``).

    A frame is complete when a line of a later frame arrives (a recorder writes every detection of a
    frame before the next frame's), or at ``flush`` (the recording is over). A line of an earlier frame
    than the one being read comes too late for its frame: it is dropped, with a warning (a file sorted
    by vehicle, as NGSIM's releases are, is not a live recording: predict it with ``--tracks``)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.lines = 0  # lines read so far (error messages name the line in the file)
        self.late = 0  # lines dropped for coming after a later frame
        self._frame: int | None = None  # the frame being read
        self._pending: list[dict[str, np.ndarray]] = []  # its rows so far (parts of one frame only)

    def feed(self, data: bytes) -> list[tuple[int, dict[str, np.ndarray]]]:
        """The frames that ``data`` (complete lines) completes, in order: (Frame_ID, columns)."""
        before, self.lines = self.lines, self.lines + data.count(b"\n")
        if not data.strip():
            return []
        try:
            cols = table_from_ngsim(parse_ngsim_text(self.path, data))
        except InputError as exc:  # its line numbers count from this chunk's first line
            raise InputError(self.path, exc.reason, line=None if exc.line is None else exc.line + before,
                             column=exc.column) from None
        frame = cols["frame"]
        out = []
        starts = np.flatnonzero(np.r_[True, frame[1:] != frame[:-1]])
        for a, b in zip(starts, np.r_[starts[1:], len(frame)]):
            f = int(frame[a])
            part = {c: v[a:b] for c, v in cols.items()}
            if self._frame is None or f > self._frame:
                out.extend(self.flush())
                self._frame = f
                self._pending = [part]
            elif f == self._frame:
                self._pending.append(part)
            else:
                self.late += b - a
                log.warning("%s: %d line(s) of frame %d after frame %d dropped (a recording is followed frame by "
                            "frame, in order)", self.path.name, b - a, f, self._frame)
        return out

    def flush(self) -> list[tuple[int, dict[str, np.ndarray]]]:
        """The frame being read, taken as complete (none when there is none)."""
        if self._frame is None or not self._pending:
            return []
        parts, self._pending = self._pending, []
        return [(self._frame, {c: np.concatenate([p[c] for p in parts]) for c in parts[0]})]
