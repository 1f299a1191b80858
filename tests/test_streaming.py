"""Online prediction (``trajpool.streaming``): a recording replayed frame by frame predicts what
``Predictor.predict`` predicts on the same rows (vehicles, means, covariances, probabilities), through
gaps, absences and late arrivals; the buffers stay the same size over a long replay; ``predict --follow``
tails a growing NGSIM text file and stops cleanly on Ctrl-C."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from test_predict import write_checkpoint, write_ngsim_scene
from trajpool.constants import FT
from trajpool.data.readers import read_tracks
from trajpool.data.readers.highd import lane_from_lateral
from trajpool.data.readers.ngsim_text import parse_ngsim_text
from trajpool.data.tracks import COLUMNS, US101_LANE_ROLES, RecordingInfo, TrackTable
from trajpool.data.writers import write_ngsim_text
from trajpool.errors import InputError
from trajpool.predict import NoPrediction, PredictionResult, Predictor
from trajpool.streaming import WINDOW_FRAMES, NgsimFrames, StreamingPredictor

pytestmark = pytest.mark.usefixtures("one_thread")

LANE = 3.66
FIRST, LAST = 100, 249  # the stream scene's frames (15 s)
ABSENT = {3: range(150, 152), 4: range(140, 165), 5: range(170, 175)}  # a filled gap, away 2.5 s, a 0.5 s gap
LATE = (6, 130)  # vehicle 6 appears at frame 130: no prediction before 160
CHECK = (129, 130, 150, 151, 152, 159, 160, 164, 165, 175, 194, 195, 204, 205, 230, 249)


def stream_columns() -> dict[str, np.ndarray]:
    """Seven vehicles on three lanes (metres): vehicle 3 misses 2 frames (cleaning fills them), vehicle 4 is
    away 2.5 s (forgotten, back as a new track), vehicle 5 misses 5 frames (a new track, not forgotten),
    vehicle 6 appears late, vehicle 7 speeds up and changes lanes (headings, Vr and the grid move)."""
    frames = np.arange(FIRST, LAST + 1)
    cols: dict[str, list] = {c: [] for c in COLUMNS}
    specs = [(1, 2, 0.0, 20.0), (2, 2, 25.0, 18.0), (3, 1, 10.0, 22.0), (4, 3, -15.0, 16.0), (5, 1, -20.0, 21.0),
             (6, 3, 12.0, 15.0), (7, 2, -30.0, 15.0)]
    for vid, lane, y0, v in specs:
        f = frames[frames >= (LATE[1] if vid == LATE[0] else FIRST)]
        f = f[~np.isin(f, list(ABSENT.get(vid, ())))]
        t = (f - FIRST) / 10.0
        x = np.full(len(f), (lane - 0.5) * LANE)
        speed, y, lanes = np.full(len(f), v), 50.0 + y0 + v * t, np.full(len(f), lane)
        if vid == 7:  # +1 m/s² from frame 150, a 2 s lane change 2 → 3 from frame 180
            ta = np.clip(t - 5.0, 0, None)
            speed, y = v + ta, 50.0 + y0 + v * t + 0.5 * ta**2
            x = x + LANE * np.clip((f - 180) / 20.0, 0, 1)
            lanes = np.where(f >= 190, 3, 2)
        for name, values in (("recording", np.zeros(len(f), int)), ("vehicle", np.full(len(f), vid)), ("frame", f),
                             ("x", x), ("y", y), ("speed", speed), ("accel", np.zeros(len(f))), ("lane", lanes),
                             ("length", np.full(len(f), 4.5)), ("width", np.full(len(f), 1.8)),
                             ("vclass", np.full(len(f), 2))):
            cols[name].append(values)
    out = {k: np.concatenate(v) for k, v in cols.items()}
    order = np.lexsort((out["vehicle"], out["frame"]))  # a recorder's order: frame by frame
    return {k: v[order] for k, v in out.items()}


def ngsim_columns(cols: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    n = len(cols["frame"])
    return {"Vehicle_ID": cols["vehicle"], "Frame_ID": cols["frame"], "Total_Frames": np.full(n, 150),
            "Global_Time": cols["frame"] * 100, "Local_X": cols["x"] / FT, "Local_Y": cols["y"] / FT,
            "Global_X": cols["x"] / FT, "Global_Y": cols["y"] / FT, "v_Length": cols["length"] / FT,
            "v_Width": cols["width"] / FT, "v_Class": cols["vclass"], "v_Vel": cols["speed"] / FT,
            "v_Acc": cols["accel"] / FT, "Lane_ID": cols["lane"], "Preceding": np.zeros(n), "Following": np.zeros(n),
            "Space_Headway": np.zeros(n), "Time_Headway": np.zeros(n)}


def write_stream_scene(folder: Path) -> Path:
    path = folder / "trajectories-0750am-0805am.txt"  # US-101's name: the reader knows its lanes
    write_ngsim_text(path, ngsim_columns(stream_columns()))
    return path


def push_ngsim(stream: StreamingPredictor, path: Path) -> dict[int, PredictionResult]:
    """Every frame of an NGSIM text file pushed in NGSIM's own units (ft, ft/s, Frame_ID), in frame order."""
    raw = parse_ngsim_text(path)
    out = {}
    for f in np.unique(raw["Frame_ID"]):
        s = raw["Frame_ID"] == f
        out[int(f)] = stream.push(int(f), raw["Vehicle_ID"][s], raw["Local_X"][s], raw["Local_Y"][s], raw["v_Vel"][s],
                                  raw["Lane_ID"][s], accel=raw["v_Acc"][s], length=raw["v_Length"][s],
                                  width=raw["v_Width"][s], vclass=raw["v_Class"][s])
    return out


def push_table(stream: StreamingPredictor, table: TrackTable, columns=("speed", "lane")) -> dict[int, PredictionResult]:
    """Every frame of a track table pushed in trajpool's metres (``inputs="trajpool"``)."""
    out = {}
    for f in np.unique(table.frame):
        s = table.frame == f
        given = {c: getattr(table, c)[s] if c in columns else None for c in ("speed", "lane")}
        out[int(f)] = stream.push(int(f), table.vehicle[s], table.x[s], table.y[s], given["speed"], given["lane"],
                                  accel=table.accel[s], length=table.length[s], width=table.width[s],
                                  vclass=table.vclass[s])
    return out


def offline(predictor: Predictor, tracks, at: int, **kwargs) -> PredictionResult | NoPrediction:
    """``Predictor.predict`` at frame ``at`` (on the rows up to it: what a stream has seen), or its refusal."""
    try:
        return predictor.predict(tracks, at=at, **kwargs)
    except NoPrediction as exc:
        return exc


def assert_same(online: PredictionResult, ref: PredictionResult | NoPrediction, what: str) -> None:
    if isinstance(ref, NoPrediction):
        assert len(online) == 0, what
    else:
        np.testing.assert_array_equal(online.vehicle, ref.vehicle, err_msg=what)
        np.testing.assert_array_equal(online.frame, ref.frame, err_msg=what)
        assert (online.coordinates, online.units, online.probs.shape) == (ref.coordinates, ref.units, ref.probs.shape)
        np.testing.assert_allclose(online.origin, ref.origin, atol=1e-6, err_msg=what)
        np.testing.assert_allclose(online.probs, ref.probs, atol=1e-5, err_msg=what)
        np.testing.assert_allclose(online.mean, ref.mean, atol=1e-3, err_msg=what)  # float32 inputs: µm apart
        np.testing.assert_allclose(online.cov, ref.cov, rtol=1e-4, atol=1e-3, err_msg=what)
    assert ({(s["vehicle"], s["reason"]) for s in online.skipped}
            == {(s["vehicle"], s["reason"]) for s in ref.skipped}), what


def first_predicted(results: dict[int, PredictionResult]) -> dict[int, list[int]]:
    """Per vehicle, the frames it was predicted at."""
    seen: dict[int, list[int]] = {}
    for f, r in sorted(results.items()):
        for v in r.vehicle.tolist():
            seen.setdefault(v, []).append(f)
    return seen


# ---------------------------------------------------------------- the stream equals the offline path


@pytest.mark.parametrize("scene, model", [("stream", "polar_vr"), ("stream", "csp"), ("test_predict", "polar_vr")])
def test_a_replayed_ngsim_file_predicts_what_predict_predicts(tmp_path, scene, model):
    path = write_stream_scene(tmp_path) if scene == "stream" else write_ngsim_scene(tmp_path)
    write_checkpoint(tmp_path / "m.pt", model)
    predictor = Predictor.from_checkpoint(tmp_path / "m.pt")
    table = read_tracks([path])
    stream = StreamingPredictor(predictor, recording=table.recordings[0])  # NGSIM's own units in and out
    results = push_ngsim(stream, path)
    last = int(table.frame.max())
    for f in [f for f in CHECK if f <= last] + [last]:
        assert_same(results[f], offline(predictor, table.take(table.frame <= f), f), f"frame {f}")
    assert results[last].units == "ft" and results[last].coordinates == "source"
    seen = first_predicted(results)
    if scene == "test_predict":  # vehicle 6 appears at frame 160: 2 s of history at the end, never predicted
        assert 6 not in seen and {s["reason"] for s in results[last].skipped if s["vehicle"] == 6} == {"short_history"}
        return
    assert seen[6][0] == LATE[1] + 30 and seen[1] == list(range(FIRST + 30, LAST + 1))
    assert 150 not in seen[3] and 151 not in seen[3] and 152 in seen[3]  # the 2-frame gap filled: history kept
    assert min(f for f in seen[4] if f >= 140) == 165 + 30  # away 2.5 s: a new track, 3 s after it is back
    assert min(f for f in seen[5] if f >= 170) == 175 + 30  # a 5-frame gap: a new track too


def test_vehicles_are_forgotten_and_held_again(tmp_path):
    write_checkpoint(tmp_path / "cv.pt", "cv")
    path = write_stream_scene(tmp_path)
    stream = StreamingPredictor(Predictor.from_checkpoint(tmp_path / "cv.pt"), units="ft", forget_after_s=1.0)
    raw = parse_ngsim_text(path)
    held = {}
    for f in np.unique(raw["Frame_ID"]):
        s = raw["Frame_ID"] == f
        stream.push(int(f), raw["Vehicle_ID"][s], raw["Local_X"][s], raw["Local_Y"][s], raw["v_Vel"][s],
                    raw["Lane_ID"][s])
        held[int(f)] = stream.held
    assert 4 in held[149] and 4 not in held[150] and 4 in held[165]  # last seen at 139: forgotten after 1 s
    assert 5 in held[174]  # 0.5 s away: still held (its next row starts a new track all the same)
    assert held[129] == [1, 2, 3, 4, 5, 7] and 6 in held[130]


def test_noisy_speeds_are_fitted_to_the_positions_as_offline(tmp_path):
    """A speed column that jitters like differenced position noise: the running jitter chooses the positions'
    fit (data/speeds.py) as the offline path does on the same rows, and the rows held suffice for it."""
    from trajpool.data.labels import track_index
    from trajpool.data.speeds import speed_jitter

    write_checkpoint(tmp_path / "m.pt", "polar_vr")
    predictor = Predictor.from_checkpoint(tmp_path / "m.pt")
    cols = stream_columns()
    cols["speed"] = cols["speed"] + np.random.default_rng(0).normal(0, 1.5, len(cols["speed"]))
    rec = RecordingInfo(name="noisy", source="<test>", location="us101", lane_roles=dict(US101_LANE_ROLES))
    table = TrackTable.from_columns(cols, [rec]).sort()
    stream = StreamingPredictor(predictor, recording=rec, inputs="trajpool", frame="trajpool")
    results = push_table(stream, table)
    assert stream.current_speed_source() == "positions"
    idx = track_index(table.recording, table.vehicle, table.frame)  # no gap above 3 frames matters here
    assert stream.jitter == pytest.approx(speed_jitter(table.speed, idx, table.recording, 1)[0], abs=0.02)
    for f in (160, 195, 205, 249):
        assert_same(results[f], offline(predictor, table.take(table.frame <= f), f, frame="trajpool"), f"frame {f}")


def test_speed_and_lane_are_derived_where_not_pushed(tmp_path):
    """x and y only: the speed from the displacement to each vehicle's previous row (as ``as_track_table``),
    the lane from the lane markings (as the highD reader), in a table's own metres."""
    write_checkpoint(tmp_path / "m.pt", "polar_vr")
    predictor = Predictor.from_checkpoint(tmp_path / "m.pt")
    cols = stream_columns()
    markings = LANE * np.arange(0, 4)  # lanes 1–3
    cols["lane"] = lane_from_lateral(cols["x"] - markings[0], markings - markings[0])
    stream = StreamingPredictor(predictor, units="m", location="us101", lane_markings=markings)
    table = TrackTable.from_columns(cols, [RecordingInfo(name="x", source="<test>")]).sort()
    results = push_table(stream, table, columns=())
    given = {k: v for k, v in cols.items() if k in ("vehicle", "frame", "x", "y", "lane")}
    for f in (130, 160, 205, 249):
        cut = {k: v[cols["frame"] <= f] for k, v in given.items()}
        assert_same(results[f], offline(predictor, cut, f, units="m", location="us101"), f"frame {f}")


def test_the_buffers_do_not_grow_over_a_long_replay(tmp_path):
    """A minute of traffic (110 windows' worth), a vehicle entering every second and leaving 10 s later (60
    vehicles, 10 at a time): the buffers reach their size once and keep it; only the vehicles present are held."""
    write_checkpoint(tmp_path / "cv.pt", "cv")
    stream = StreamingPredictor(Predictor.from_checkpoint(tmp_path / "cv.pt"), units="m", location="us101",
                                capacity=4, point_only=True)
    entry = np.arange(0, 600, 10)  # vehicle i enters at frame 10 i, for 100 frames
    shapes, sizes, held, predicted = {}, {}, [], 0
    for f in range(600):
        on = np.flatnonzero((entry <= f) & (f < entry + 100))
        t = (f - entry[on]) / 10.0
        res = stream.push(f, on + 1, (on % 3 + 0.5) * LANE, 20.0 * t, 20.0, on % 3 + 1)
        predicted += len(res)
        held.append(len(stream.held))
        if f in (150, 599):
            shapes[f], sizes[f] = stream.buffer_shapes(), stream.nbytes
    assert shapes[150] == shapes[599] and sizes[150] == sizes[599]
    assert stream.capacity == 16 and shapes[599]["x"] == (16, WINDOW_FRAMES)  # 4 → 8 → 16 for 11 at once
    assert max(held) <= 11 and predicted > 3000


def test_pushes_are_checked():
    predictor = Predictor(*_cv())
    with pytest.raises(InputError, match="no units given"):
        StreamingPredictor(predictor)
    with pytest.raises(InputError, match="at least 0.4 s"):
        StreamingPredictor(predictor, units="m", forget_after_s=0.2)
    stream = StreamingPredictor(predictor, units="m")
    stream.push(10, [1, 2], [1.8, 5.5], [0.0, 10.0], [20.0, 20.0], [1, 2])
    with pytest.raises(InputError, match="frame 10 pushed after frame 10: push each frame once, in order"):
        stream.push(10, [1], [1.8], [2.0], [20.0], [1])
    with pytest.raises(InputError, match="no lanes pushed and no lane_markings"):
        stream.push(11, [1], [1.8], [2.0], [20.0])
    with pytest.raises(InputError, match="2 values for 1 vehicle"):
        stream.push(12, [1], [1.8, 2.0], [2.0], [20.0], [1])


def _cv():
    from trajpool.features import feature_config_for
    from trajpool.models import create_model

    model = create_model("cv")
    return model, asdict(feature_config_for(model))


@pytest.mark.slow
def test_a_simulated_scene_replayed_with_the_lane_context(tmp_path):
    """A SUMO scene (lane changes, merges, vehicles entering and leaving), a Polar-Vr with trajpool's
    recipe's speed anchor and lane context reading a lane map: the stream equals the offline path."""
    pytest.importorskip("sumo")
    import torch

    from trajpool.data.cleaning import clean
    from trajpool.data.lanes import map_from_tables
    from trajpool.features import feature_config_for
    from trajpool.models import create_model
    from trajpool.sim.simulate import simulate

    sim = simulate("us101", tmp_path / "sim", minutes=0.2, seed=3, warmup=60.0)
    table = read_tracks([sim.path])
    torch.manual_seed(0)
    model = create_model("polar_vr", anchor="speed", lane_context=True)
    model.set_normalization(torch.zeros(model.input_dim), torch.full((model.input_dim,), 10.0))
    lane_map = map_from_tables(clean(table)[0], "the scene itself")
    predictor = Predictor(model, asdict(feature_config_for(model)), lane_map=lane_map)
    stream = StreamingPredictor(predictor, recording=table.recordings[0], inputs="trajpool")
    results = push_table(stream, table)
    last = int(table.frame.max())
    assert len(results[last]) >= 20
    for f in (int(table.frame.min()) + 30, last - 60, last - 17, last):
        assert_same(results[f], offline(predictor, table.take(table.frame <= f), f), f"frame {f}")


# ---------------------------------------------------------------- trajpool predict --follow


def _lines(path: Path) -> list[bytes]:
    return path.read_bytes().splitlines(keepends=True)


def _writer(path: Path, lines: list[bytes], split_at: int, pause: float, every: int = 25) -> threading.Thread:
    """Appends ``lines`` to ``path`` as a recorder would, line ``split_at`` in two halves ``pause`` s apart."""
    def write() -> None:
        with open(path, "ab") as f:
            for i, line in enumerate(lines):
                if i == split_at:
                    f.write(line[: len(line) // 2])
                    f.flush()
                    time.sleep(pause)
                    f.write(line[len(line) // 2:])
                else:
                    f.write(line)
                f.flush()
                if i % every == 0:
                    time.sleep(0.002)
    thread = threading.Thread(target=write, daemon=True)
    thread.start()
    return thread


def test_follow_prints_the_offline_predictions_of_each_frame(tmp_path, capsys):
    from trajpool.cli import main

    scene = write_stream_scene(tmp_path)
    write_checkpoint(tmp_path / "run" / "best.pt", "csp")
    lines = _lines(scene)
    live = tmp_path / "live" / scene.name
    live.parent.mkdir()
    live.touch()
    writer = _writer(live, lines, split_at=len(lines) // 2, pause=0.4)
    assert main(["predict", str(tmp_path / "run"), "--follow", str(live), "--idle-timeout", "1.5"]) == 0
    writer.join()
    out = capsys.readouterr().out
    assert out.endswith("\n")
    printed = [json.loads(line) for line in out.splitlines()]
    assert [p["frame"] for p in printed] == list(range(FIRST, LAST + 1))  # every frame, the last one at the end
    head = printed[-1]
    assert head["schema_version"] == 2 and head["coordinates"] == "source" and head["units"]["position"] == "ft"
    assert head["modes_per_prediction"] == 9 and head["covariances"] is True
    predictor = Predictor.from_checkpoint(tmp_path / "run")
    table = read_tracks([scene])
    for line in printed:
        if line["frame"] not in CHECK + (LAST,):
            continue
        # the rows up to the frame, what had arrived: on the whole file cleaning would give vehicle 3 rows at
        # frames 150-151, interpolated towards its row at 152 (data/cleaning.py), and predict it there
        ref = offline(predictor, table.take(table.frame <= line["frame"]), line["frame"])
        if isinstance(ref, NoPrediction):
            assert line["predictions"] == [] and line["skipped"], line["frame"]
            continue
        want = ref.to_json()
        assert {k: v for k, v in line.items() if k not in ("frame", "predictions", "skipped")} == \
            {k: v for k, v in want.items() if k not in ("predictions", "skipped")}
        assert [(p["vehicle"], p["frame"]) for p in line["predictions"]] == \
            [(p["vehicle"], p["frame"]) for p in want["predictions"]]
        for got, ref_p in zip(line["predictions"], want["predictions"]):
            assert [m["mode"] for m in got["modes"]] == [m["mode"] for m in ref_p["modes"]]
            np.testing.assert_allclose([m["mean"] for m in got["modes"]], [m["mean"] for m in ref_p["modes"]],
                                       atol=2e-3)
            np.testing.assert_allclose([m["probability"] for m in got["modes"]],
                                       [m["probability"] for m in ref_p["modes"]], atol=1e-5)
            np.testing.assert_allclose([m["cov"] for m in got["modes"]], [m["cov"] for m in ref_p["modes"]],
                                       rtol=1e-4, atol=2e-3)


def test_follow_groups_lines_into_frames_and_drops_late_ones(tmp_path, caplog):
    raw = ngsim_columns(stream_columns())
    path = tmp_path / "x.txt"
    write_ngsim_text(path, raw)
    data = path.read_bytes().splitlines(keepends=True)
    frames = NgsimFrames(path)
    n100 = int((raw["Frame_ID"] == 100).sum())
    assert frames.feed(b"".join(data[: n100 - 1])) == []  # frame 100 is not complete without a later line
    done = frames.feed(b"".join(data[n100 - 1: n100 + 2]))  # its last line, then frame 101 begins
    assert [f for f, _ in done] == [100] and len(done[0][1]["vehicle"]) == n100
    assert frames.feed(data[0]) == [] and frames.late == 1  # a line of frame 100 after frame 101: too late
    assert "1 line(s) of frame 100 after frame 101 dropped" in caplog.text
    with pytest.raises(InputError, match=r"x\.txt, line 13, column 4: "):
        frames.feed(b"".join(data[n100 + 2: n100 + 5]) + b"1 2 3\n")  # the line in the stream, not in the chunk
    assert [f for f, _ in frames.flush()] == [101]


def test_follow_grammar(tmp_path, capsys):
    from trajpool.cli import main

    for argv, message in (
            ([], "one of the arguments --tracks --follow is required"),
            (["--tracks", "t.txt"], "the following arguments are required: --out"),
            (["--tracks", "t.txt", "--follow", "f.txt"], "argument --follow: not allowed with argument --tracks"),
            (["--follow", "f.txt", "--out", "p.json"], "argument --out: not allowed with argument --follow"),
            (["--follow", "f.txt", "--at", "5"], "argument --at: not allowed with argument --follow"),
            (["--tracks", "t.txt", "--out", "p.json", "--idle-timeout", "1"],
             "argument --idle-timeout: only with --follow"),
            (["--follow", "f.txt", "--idle-timeout", "-1"], "argument --idle-timeout: must be a number ≥ 0, got -1")):
        with pytest.raises(SystemExit) as exit_:
            main(["predict", "run", *argv])
        assert exit_.value.code == 2
        assert f"trajpool predict: error: {message}" in capsys.readouterr().err


def test_ctrl_c_stops_follow_cleanly_with_complete_lines(tmp_path):
    scene = write_stream_scene(tmp_path)
    write_checkpoint(tmp_path / "run" / "best.pt", "csp")
    live = tmp_path / "live" / scene.name
    live.parent.mkdir()
    live.touch()
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1] / "src"), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "trajpool", "predict", str(tmp_path / "run"), "--follow",
                             str(live), "--point-only", "--threads", "1"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env)
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.extend(iter(proc.stdout.readline, b"")), daemon=True)  # type: ignore
    reader.start()
    writer = _writer(live, _lines(scene), split_at=40, pause=0.2, every=5)
    deadline = time.monotonic() + 120
    while len(got) < 40 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    rc = proc.wait(timeout=60)
    reader.join(timeout=10)
    writer.join(timeout=30)
    err = proc.stderr.read().decode()  # type: ignore[union-attr]
    assert rc == 0, err
    assert "Traceback" not in err and "interrupted" not in err
    assert len(got) >= 40 and all(line.endswith(b"\n") for line in got)
    printed = [json.loads(line) for line in got]  # every line a whole JSON object
    assert [p["frame"] for p in printed] == list(range(FIRST, FIRST + len(printed)))
    assert all(p["modes_per_prediction"] == 1 and p["covariances"] is False for p in printed)

