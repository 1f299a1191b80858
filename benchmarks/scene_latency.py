"""Whole-scene latency: one frame of 10–200 vehicles predicted at once, vehicle by vehicle, by the streaming
predictor at 10 Hz, and against the matmul-bound limit of the forward pass.

    .venv/bin/python benchmarks/scene_latency.py [--quick] [--out benchmarks/results] [--sizes 10 50 100 200]
        [--threads 1 2] [--models polar_vr csp] [--repeats N] [--replay-s 30] [--stream-vehicles 100] [--no-pace]

Scenes are made here: five lanes of vehicles 25 m apart (±5 m) at 20–28 m/s by lane, each speed wobbling
by ±0.5 m/s, so every vehicle has 3 s of history and the neighbours of a highway at NGSIM-like density
(the table gives their mean number per vehicle, in the model's own neighbourhood). Models: Polar-Vr and CSP
with maneuver recognition (9 modes × 25 steps), untrained weights normalised on the scene: the compute is a
trained model's, the numbers they predict are not. For each model and torch thread count, p50 and p99 over
repeated calls of

(a) ``Predictor.predict(table, at=t)``: the whole frame in one batched call, the table holding each
    vehicle's last 6 s (``forward``: the model's own call on the assembled batch, within it);
(b) ``Predictor.predict(table, at=t, vehicles=[v])`` for every vehicle in turn: the frame's time, and per
    vehicle;
(c) ``StreamingPredictor.push``, push to ``PredictionResult``, over every frame of a ``--stream-vehicles``
    recording (vehicles leave at the end of the section and new ones enter) replayed at 10 Hz (paced by
    the wall clock; ``--no-pace`` pushes back to back), after its buffers fill: 10 Hz is sustained when
    the p99 is under the 100 ms between frames;
(d) the matmul-bound limit of the forward pass of the ``--stream-vehicles`` frame: its FLOPs (the LSTM
    encoder over every ego and every neighbour entry of the batch, the pooling, the maneuver heads, the
    decoder over 9 modes × 25 steps: input projection once, 24 recurrent products, the output layer)
    divided by this machine's GEMM rate measured at exactly those shapes and thread counts.

Writes ``scene_latency.json`` (every figure, the machine and its load) and ``scene_latency.md`` in ``--out``.
``--quick`` (a minute or two): 10 and 50 vehicles, one thread, 8 s of replay. Latency is measured here,
never asserted in tests.
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from run import machine, write_results  # noqa: E402
from trajpool.constants import FUT_LEN, HIST_LEN, NUM_MODES  # noqa: E402
from trajpool.data.batch import BatchAssembler  # noqa: E402
from trajpool.data.cleaning import clean  # noqa: E402
from trajpool.data.dataset import Dataset  # noqa: E402
from trajpool.data.tracks import US101_LANE_ROLES, RecordingInfo, SourceFrame, TrackTable  # noqa: E402
from trajpool.features import FeatureConfig, feature_config_for  # noqa: E402
from trajpool.models import create_model  # noqa: E402
from trajpool.models.normalization import feature_stats  # noqa: E402
from trajpool.predict import Predictor  # noqa: E402
from trajpool.streaming import WINDOW_FRAMES, StreamingPredictor  # noqa: E402

LANES = 5
LANE_W = 3.66  # m
GAP_M = 25.0  # mean distance between two vehicles of a lane
LANE_SPEED = (28.0, 26.0, 24.0, 22.0, 20.0)  # m/s, lane 1 (median) first
SCENE_FRAMES = 60  # 6 s: every vehicle has 3 s of history and the 5.4 s the streaming path holds
FRAME_S = 0.1  # 10 Hz


# ---- scenes ------------------------------------------------------------------------------------------

def scene(n: int, frames: int, seed: int = 0, wrap: bool = False) -> TrackTable:
    """``n`` vehicles on five lanes over ``frames`` 10 Hz frames (module docstring). ``wrap``: the section is
    as long as a lane's vehicles need, and a vehicle that drives off its end enters again at its start
    under a new id (a recording with traffic coming and going, always ``n`` vehicles present)."""
    rng = np.random.default_rng(seed)
    lane = np.arange(n) % LANES + 1
    per_lane = np.bincount(lane, minlength=LANES + 1)[1:]
    length = GAP_M * per_lane.max() if wrap else np.inf
    slot = np.arange(n) // LANES
    y0 = slot * GAP_M + rng.uniform(-5, 5, n)
    v0 = np.asarray(LANE_SPEED)[lane - 1]
    amp, period, phase = 0.5, rng.uniform(6, 12, n), rng.uniform(0, 2 * np.pi, n)
    t = np.arange(frames) * FRAME_S
    wobble = amp * np.sin(2 * np.pi * t[None] / period[:, None] + phase[:, None])  # (n, T) m/s
    speed = v0[:, None] + wobble
    dist = y0[:, None] + v0[:, None] * t[None] - amp * period[:, None] / (2 * np.pi) * (
        np.cos(2 * np.pi * t[None] / period[:, None] + phase[:, None]) - np.cos(phase[:, None]))
    lap = np.floor(dist / length).astype(np.int64) if wrap else np.zeros(dist.shape, np.int64)
    accel = np.gradient(speed, FRAME_S, axis=1)
    x = ((lane - 0.5) * LANE_W)[:, None] + 0.1 * np.sin(t[None] * 0.7 + phase[:, None])
    cols = {"recording": np.zeros(n * frames, np.int32),
            "vehicle": (np.arange(n)[:, None] + 1 + n * lap).ravel(), "frame": np.tile(np.arange(frames), n),
            "x": x.ravel(), "y": (dist - lap * length if wrap else dist).ravel(), "speed": speed.ravel(),
            "accel": accel.ravel(),
            "lane": np.repeat(lane, frames), "length": np.full(n * frames, 4.5), "width": np.full(n * frames, 1.8),
            "vclass": np.full(n * frames, 2)}
    info = RecordingInfo(name=f"scene-{n}", source="benchmarks/scene_latency.py", location="us101",
                         lane_roles=dict(US101_LANE_ROLES), extra={"source_frame": SourceFrame().to_json()})
    return TrackTable.from_columns(cols, [info]).sort()


def frame_batch(predictor: Predictor, table: TrackTable, t: int):
    """The batch ``Predictor.predict(table, at=t)`` feeds its model (its own steps, up to the model call)."""
    cleaned, _ = clean(table)
    pairs = np.array([[0, t]], np.int64)
    triples = predictor._samples(cleaned, pairs, None)
    ds = Dataset.from_tracks(cleaned, samples=triples, lane_map=predictor.lane_map)
    return BatchAssembler(ds, FeatureConfig.from_mapping(predictor.features))(np.arange(ds.num_samples))


def make_predictor(name: str, table: TrackTable) -> Predictor:
    torch.manual_seed(0)
    model = create_model(name, maneuvers=True)
    fc = feature_config_for(model)
    probe = Predictor(model, asdict(fc))
    model.set_normalization(*feature_stats(frame_batch(probe, table, int(table.frame.max()))))
    return Predictor(model.eval(), asdict(fc))


# ---- timing ------------------------------------------------------------------------------------------

def stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "mean": float(a.mean()),
            "min": float(a.min()), "max": float(a.max()), "n": len(ms)}


def timed(fn, repeats: int, warmup: int = 2) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(1000 * (time.perf_counter() - t0))
    return out


def bench_frame(predictor: Predictor, table: TrackTable, repeats: int, one_by_one_repeats: int) -> dict[str, Any]:
    """(a) and (b) at the scene's last frame."""
    t = int(table.frame.max())
    batch = frame_batch(predictor, table, t)
    vehicles = np.unique(table.vehicle[table.frame == t]).tolist()

    def forward() -> None:
        with torch.inference_mode():
            predictor.model(batch, modes="all")

    def each() -> None:
        for v in vehicles:
            predictor.predict(table, at=t, vehicles=[v])

    batched = timed(lambda: predictor.predict(table, at=t), repeats)
    one = timed(each, one_by_one_repeats, warmup=1)
    nbrs = int(batch.nbr_mask.sum())
    return {"vehicles": len(vehicles), "neighbours_per_vehicle": nbrs / max(len(vehicles), 1),
            "batched_ms": stats(batched), "forward_ms": stats(timed(forward, repeats)),
            "one_by_one_ms": stats(one), "one_by_one_per_vehicle_ms": stats([m / len(vehicles) for m in one])}


def bench_stream(predictor: Predictor, table: TrackTable, pace: bool) -> dict[str, Any]:
    """(c): every frame pushed (paced at 10 Hz), the push-to-result latency after the buffers fill."""
    stream = StreamingPredictor(predictor, recording=table.recordings[0], inputs="trajpool", frame="trajpool")
    frames = np.unique(table.frame)
    wall, cpu, predicted = [], [], []
    start = time.perf_counter()
    for i, f in enumerate(frames.tolist()):
        if pace:
            delay = start + i * FRAME_S - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        s = table.frame == f
        c0, t0 = time.process_time(), time.perf_counter()
        res = stream.push(f, table.vehicle[s], table.x[s], table.y[s], table.speed[s], table.lane[s],
                          accel=table.accel[s], length=table.length[s], width=table.width[s], vclass=table.vclass[s])
        if i >= WINDOW_FRAMES:
            wall.append(1000 * (time.perf_counter() - t0))
            cpu.append(1000 * (time.process_time() - c0))
            predicted.append(len(res))
    late = sum(m > 1000 * FRAME_S for m in wall)
    p = stats(wall)
    return {"frames": len(wall), "paced": pace, "vehicles_present": float(np.mean(np.bincount(table.frame))),
            "predicted_per_frame": float(np.mean(predicted)), "push_ms": p, "push_cpu_ms": stats(cpu),
            "frames_over_100ms": late, "sustains_10hz": p["p99"] < 1000 * FRAME_S}


# ---- (d) the matmul-bound limit -----------------------------------------------------------------------

def gemm_shapes(model, b: int, e: int) -> list[tuple[str, int, int, int, int]]:
    """(part, m, k, n, count) of every matrix product of ``model``'s 9-mode CPU inference forward on ``b``
    egos with ``e`` neighbour entries (models/backbone.py, models/lstm.py); bias adds and element-wise work
    are left out. Products are written (m × k) @ (k × n)."""
    s = b + (e if model.pooling.uses_neighbours else 0)  # sequences through the shared encoder
    f, emb, hid = model.input_dim, model.embed.out_features, model.encoder.hidden_size
    shapes = [("embedding", s * HIST_LEN, f, emb, 1), ("encoder input", s * HIST_LEN, emb, 4 * hid, 1),
              ("encoder recurrence", s, hid, 4 * hid, HIST_LEN), ("ego dynamics", b, hid, model.dyn.out_features, 1)]
    p = model.pooling
    if hasattr(p, "conv1"):  # CSP: the two convolutions as row-window products (pooling/csp.py)
        c1, c2 = p.conv1, p.conv2
        shapes += [("pooling conv 1", b * 11, c1.in_channels * 9, c1.out_channels, 1),
                   ("pooling conv 2", b * 9, c2.in_channels * 3, c2.out_channels, 1)]
    elif hasattr(p, "mlp"):  # S-GAN, Polar, Polar-Vr: the valid neighbours only (pooling/sgan.py)
        shapes += [("pooling position", e, p.pos_embed.in_features, p.pos_embed.out_features, 1),
                   ("pooling mlp", e, p.mlp.in_features, p.mlp.out_features, 1)]
    else:
        raise ValueError(f"no FLOP count for the pooling of {model.name}")
    enc = model.lat_head.in_features
    n, dh = b * NUM_MODES, model.decoder.hidden_size
    shapes += [("maneuver heads", b, enc, 3, 2),
               ("decoder input (once)", 4 * dh, model.decoder.input_size, n, 1),
               ("decoder recurrence", 4 * dh, dh, n, FUT_LEN - 1),
               ("output layer", model.out.out_features, dh, n, FUT_LEN)]
    return shapes


def gemm_ms(m: int, k: int, n: int, min_s: float = 0.05) -> float:
    """Median milliseconds of one float32 (m × k) @ (k × n) product here, with the threads set now."""
    if min(m, k, n) == 0:
        return 0.0
    a, bm, out = torch.randn(m, k), torch.randn(k, n), torch.empty(m, n)
    for _ in range(3):
        torch.mm(a, bm, out=out)
    times: list[float] = []
    t_end = time.perf_counter() + min_s
    while len(times) < 10 or (time.perf_counter() < t_end and len(times) < 2000):
        t0 = time.perf_counter()
        torch.mm(a, bm, out=out)
        times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times)


def matmul_bound(model, batch, forward_ms: float, batched_ms: float) -> dict[str, Any]:
    b, e = int(batch.hist.shape[0]), int(batch.nbr_mask.sum())
    parts = []
    for part, m, k, n, count in gemm_shapes(model, b, e):
        one = gemm_ms(m, k, n)
        flops = 2.0 * m * k * n * count
        parts.append({"part": part, "m": m, "k": k, "n": n, "count": count, "gflop": flops / 1e9,
                      "ms": one * count, "gflops_per_s": flops / 1e9 / (one * count / 1000) if one else None})
    gflop, bound = sum(p["gflop"] for p in parts), sum(p["ms"] for p in parts)
    return {"egos": b, "neighbour_entries": e, "gflop": gflop, "gemm_bound_ms": bound, "parts": parts,
            "forward_ms_p50": forward_ms, "batched_ms_p50": batched_ms,
            "bound_share_of_forward": bound / forward_ms, "bound_share_of_batched": bound / batched_ms}


# ---- report ------------------------------------------------------------------------------------------

def _pp(s: dict[str, float]) -> str:
    return f"{s['p50']:.1f} / {s['p99']:.1f}"


def markdown(res: dict[str, Any]) -> list[str]:
    mc = res["machine"]
    lines = ["# Scene latency (9 modes × 25 steps, untrained weights, float32 CPU)", "",
             f"{mc['cpu_model']}, {mc['cores']} cores, torch {mc['torch']}; load average "
             f"{mc['load_average_start']} at the start, {mc.get('load_average_end')} at the end. "
             "Milliseconds, p50 / p99.", "",
             "## (a) one batched call per frame, (b) one call per vehicle", "",
             "| model | threads | vehicles | neighbours / vehicle | (a) batched | forward in it | (b) one by one | "
             "(b) per vehicle |", "|---|---|---|---|---|---|---|---|"]
    for r in res["frames"]:
        lines.append(f"| {r['model']} | {r['threads']} | {r['vehicles']} | {r['neighbours_per_vehicle']:.1f} | "
                     f"{_pp(r['batched_ms'])} | {_pp(r['forward_ms'])} | {_pp(r['one_by_one_ms'])} | "
                     f"{_pp(r['one_by_one_per_vehicle_ms'])} |")
    lines += ["", f"## (c) streaming: push → prediction, a {res['settings']['stream_vehicles']}-vehicle recording "
              f"replayed {'at 10 Hz' if res['settings']['pace'] else 'back to back'}", "",
              "| model | threads | frames | predicted / frame | push wall | push CPU | over 100 ms | sustains 10 Hz |",
              "|---|---|---|---|---|---|---|---|"]
    for r in res["stream"]:
        lines.append(f"| {r['model']} | {r['threads']} | {r['frames']} | {r['predicted_per_frame']:.0f} | "
                     f"{_pp(r['push_ms'])} | {_pp(r['push_cpu_ms'])} | {r['frames_over_100ms']} | "
                     f"{'yes' if r['sustains_10hz'] else 'no'} |")
    lines += ["", f"## (d) the matmul-bound limit of the {res['settings']['stream_vehicles']}-vehicle forward pass", "",
              "| model | threads | egos + neighbour entries | GFLOP | GEMMs at the measured rate | forward p50 | "
              "batched call p50 | bound / forward |", "|---|---|---|---|---|---|---|---|"]
    for r in res["bound"]:
        lines.append(f"| {r['model']} | {r['threads']} | {r['egos']} + {r['neighbour_entries']} | {r['gflop']:.2f} | "
                     f"{r['gemm_bound_ms']:.1f} | {r['forward_ms_p50']:.1f} | {r['batched_ms_p50']:.1f} | "
                     f"{r['bound_share_of_forward']:.0%} |")
    return lines


def run_all(sizes: list[int], threads: list[int], models: list[str], repeats: int, one_by_one_repeats: int,
            replay_s: float, stream_vehicles: int, pace: bool) -> dict[str, Any]:
    res: dict[str, Any] = {"machine": machine(), "frames": [], "stream": [], "bound": [],
                           "settings": {"sizes": sizes, "threads": threads, "models": models, "repeats": repeats,
                                        "one_by_one_repeats": one_by_one_repeats, "replay_s": replay_s,
                                        "stream_vehicles": stream_vehicles, "pace": pace,
                                        "weights": "untrained (normalised on the scene)"}}
    tables = {n: scene(n, SCENE_FRAMES, seed=n) for n in sorted(set(sizes) | {stream_vehicles})}
    recording = scene(stream_vehicles, WINDOW_FRAMES + round(replay_s / FRAME_S), seed=1, wrap=True)
    for name in models:
        predictor = make_predictor(name, tables[stream_vehicles])
        for th in threads:
            torch.set_num_threads(th)
            by_size = {}
            for n in sizes:
                r = bench_frame(predictor, tables[n], repeats, one_by_one_repeats if n <= 100 else 1)
                by_size[n] = r
                res["frames"].append({"model": name, "threads": th, **r})
                logging.info("%s, %d thread(s), %d vehicles: batched p50 %.1f ms, one by one p50 %.1f ms", name, th,
                             n, r["batched_ms"]["p50"], r["one_by_one_ms"]["p50"])
            s = bench_stream(predictor, recording, pace)
            res["stream"].append({"model": name, "threads": th, **s})
            logging.info("%s, %d thread(s), stream: push p50 %.1f p99 %.1f ms", name, th, s["push_ms"]["p50"],
                         s["push_ms"]["p99"])
            ref = by_size.get(stream_vehicles) or bench_frame(predictor, tables[stream_vehicles], repeats, 1)
            batch = frame_batch(predictor, tables[stream_vehicles], SCENE_FRAMES - 1)
            res["bound"].append({"model": name, "threads": th,
                                 **matmul_bound(predictor.model, batch, ref["forward_ms"]["p50"],
                                                ref["batched_ms"]["p50"])})
    res["machine"]["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="10 and 50 vehicles, one thread, 8 s of replay")
    p.add_argument("--out", type=Path, default=HERE / "results", help="folder for scene_latency.json / .md")
    p.add_argument("--sizes", type=int, nargs="+", default=None, help="vehicles per scene (default 10 50 100 200)")
    p.add_argument("--threads", type=int, nargs="+", default=None, help="torch threads (default 1 2)")
    p.add_argument("--models", nargs="+", default=["polar_vr", "csp"])
    p.add_argument("--repeats", type=int, default=None, help="calls per figure (default 30; 5 with --quick)")
    p.add_argument("--replay-s", type=float, default=None, help="seconds of recording streamed (default 30)")
    p.add_argument("--stream-vehicles", type=int, default=100, help="vehicles of the streamed recording and (d)")
    p.add_argument("--no-pace", action="store_true", help="push the frames back to back, not at 10 Hz")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    logging.getLogger("trajpool").setLevel(logging.WARNING)
    quick = args.quick
    res = run_all(args.sizes or ([10, 50] if quick else [10, 50, 100, 200]), args.threads or ([1] if quick else [1, 2]),
                  args.models, args.repeats or (5 if quick else 30), 2 if quick else 5,
                  args.replay_s if args.replay_s is not None else (8.0 if quick else 30.0), args.stream_vehicles,
                  not args.no_pace)
    write_results(args.out, "scene_latency", res, markdown(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
