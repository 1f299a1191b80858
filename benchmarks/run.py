"""The benchmark suite, one command: prepare, batch assembly, training step, inference, FLOPs vs peak.

    .venv/bin/python benchmarks/run.py [--quick] [--out benchmarks/results] [--work DIR] [--threads 2]
                                       [--repeats N] [--sections prepare assembly train infer flops]

Writes ``results.json`` and ``results.md`` in ``--out``: the machine (CPU model, cores, flags, load),
the versions, and for every figure the median and the spread (min, max) of several runs, each as a
wall-clock and a CPU-time (process time, all threads) rate: on a machine shared with other
processes the CPU-time figure is the stable one.

1. prepare: raw NGSIM text → dataset folder, rows/s and peak memory (VmHWM, each run in a fresh
   process). A 15-minute simulated scene (``data/sim15/us101-sim-s1.txt`` when present, else a
   synthetic 1.5 M-row file from ``trajpool.data.synthetic.synthetic_table``) and a full-NGSIM-size input of six
   15-minute recordings (the sim15 files present, topped up with synthetic 1.5 M-row recordings).
2. assembly: ``BatchAssembler`` samples/s on one core (``bench_data.bench_assembly``) for
   grid/cartesian, distance/polar, distance/polar_vr on the dataset prepared in 1.
3. train: the whole step as ``trajpool.train`` runs it (assembly in the loop's prefetch thread +
   forward + NLL/maneuver loss + backward + clipping + Adam) per model at batch 128 and 1024, with
   ``--threads`` threads; "data wait" is the share of the time the step waited for its batch.
4. infer: ``model(batch, modes="all")`` (9 modes, maneuvers on) latency for 1, 64 and 1,024 agents,
   float32 and (CPU) bfloat16 autocast, with the largest difference of the means between the two.
5. flops: an analytic FLOP count per sample (forward; training = 3 × forward) per model and the
   fraction of this CPU's measured float32 peak (a 4096² matmul with the same threads) reached.
6. scene: whole-scene latency (``scene_latency.py``): one frame of 10–200 vehicles batched and vehicle by
   vehicle, the streaming predictor on a 100-vehicle recording at 10 Hz, the forward pass's matmul-bound
   limit; on 1 thread and ``--threads``.

``--quick`` (~1–2 minutes): a 300 k-row synthetic scene, no full-NGSIM input, one short run each.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench_data import _ngsim_columns, bench_assembly  # noqa: E402
from bench_memory import PeakSampler  # noqa: E402
from trajpool.formatting import fmt  # noqa: E402

log = logging.getLogger("benchmarks")
SIM15 = ROOT / "data" / "sim15"
SCENE_ROWS = 1_500_000
NGSIM_RECORDINGS = 6
TRAIN_MODELS = ("slstm", "csp", "sgan", "polar", "polar_vr", "vlstm")
INFER_MODELS = ("slstm", "csp", "sgan", "polar", "polar_vr", "vlstm", "cv")
CPU_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_int8", "amx_tile", "fma")


# ---- statistics and machine --------------------------------------------------------------------------

def spread(values: list[float]) -> dict[str, float]:
    """Median, min, max and count of repeated measurements."""
    return {"median": statistics.median(values), "min": min(values), "max": max(values), "n": len(values)}


def machine() -> dict[str, Any]:
    info: dict[str, Any] = {"cpu_model": platform.processor() or platform.machine(), "flags": []}
    try:
        text = Path("/proc/cpuinfo").read_text()
        for line in text.splitlines():
            if line.startswith("model name"):
                info["cpu_model"] = line.split(":", 1)[1].strip()
            if line.startswith("flags"):
                have = set(line.split(":", 1)[1].split())
                info["flags"] = [f for f in CPU_FLAGS if f in have]
                break
        info["mem_total_gib"] = round(int(Path("/proc/meminfo").read_text().split()[1]) / 2**20, 1)
    except OSError:
        pass
    info.update(cores=os.cpu_count(), platform=platform.platform(), python=platform.python_version(),
                torch=torch.__version__, numpy=np.__version__, mkldnn=torch.backends.mkldnn.is_available(),
                load_average_start=[round(x, 2) for x in os.getloadavg()])
    return info


# ---- 1. prepare ----------------------------------------------------------------------------------------

def write_results(out: str | Path, stem: str, report: dict[str, Any], lines: list[str]) -> None:
    """``OUT/STEM.json`` (the figures, with the machine) and ``OUT/STEM.md`` (the table), printed too."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{stem}.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def synthetic_recording(path: Path, rows: int, seed: int) -> Path:
    """An NGSIM text file of ~``rows`` rows (``trajpool.data.synthetic.synthetic_table``), written once and reused."""
    if not path.exists():
        from trajpool.data.synthetic import synthetic_table
        from trajpool.data.writers import write_ngsim_text

        tmp = path.with_suffix(".tmp")
        # bench_data's density (1.5 M rows in 9000 frames); a smaller file is a shorter recording
        n_frames = max(1500, round(9000 * rows / SCENE_ROWS))
        write_ngsim_text(tmp, _ngsim_columns(synthetic_table(rows, seed=seed, n_frames=n_frames)))
        tmp.rename(path)
    return path


def scene_inputs(work: Path, quick: bool) -> dict[str, list[Path]]:
    """{"scene_15min": [one file], "ngsim_6x15min": [six files]} (the latter not with ``quick``)."""
    sims = sorted(SIM15.glob("*-sim-s*.txt")) if SIM15.is_dir() else []
    if quick:
        return {"scene_quick": [synthetic_recording(work / "us101-synthetic-300k-dense.txt", 300_000, 0)]}
    us101 = [p for p in sims if p.name.startswith("us101")]
    scene = us101[:1] or sims[:1] or [synthetic_recording(work / "us101-synthetic-s0.txt", SCENE_ROWS, 0)]
    full = list(sims[:NGSIM_RECORDINGS])
    seed = 1
    while len(full) < NGSIM_RECORDINGS:
        full.append(synthetic_recording(work / f"us101-synthetic-s{seed}.txt", SCENE_ROWS, seed))
        seed += 1
    return {"scene_15min": scene, "ngsim_6x15min": full}


def phase_prepare(out: Path, paths: list[Path]) -> dict[str, Any]:
    """Child process: one ``prepare`` with its peak memory (runs in a fresh interpreter)."""
    import shutil

    from trajpool.data.dataset import open_dataset
    from trajpool.data.prepare import prepare

    shutil.rmtree(out, ignore_errors=True)
    c0 = time.process_time()
    with PeakSampler() as m:
        prepare(paths, out)
    cpu = time.process_time() - c0
    ds = open_dataset(out)
    rows = int(len(ds.tracks["frame"]))
    return {"raw_rows": _raw_rows(paths), "clean_rows": rows, "samples": int(ds.num_samples), "cpu_s": cpu,
            **m.result()}


def _raw_rows(paths: list[Path]) -> int:
    """Lines with data in the raw files (what "raw rows/s" divides by)."""
    n = 0
    for p in paths:
        with open(p, "rb") as f:
            n += sum(chunk.count(b"\n") for chunk in iter(lambda: f.read(1 << 24), b""))
    return n


def _child(*args: str) -> dict[str, Any]:
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--phase", *args],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"benchmark phase {args[0]} failed:\n{proc.stderr[-4000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def bench_prepare(work: Path, quick: bool, repeats: int) -> tuple[dict[str, Any], Path]:
    """rows/s (wall, CPU) and peak memory per input set; returns the results and the 15-min dataset."""
    results: dict[str, Any] = {}
    dataset = work / "dataset-scene"
    for name, paths in scene_inputs(work, quick).items():
        out = dataset if name.startswith("scene") else work / f"dataset-{name}"
        runs = [_child("prepare", str(out), *map(str, paths)) for _ in range(repeats if not quick else 1)]
        raw = runs[0]["raw_rows"]
        results[name] = {
            "inputs": [str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else p.name for p in paths],
            "raw_rows": raw, "clean_rows": runs[0]["clean_rows"], "samples": runs[0]["samples"],
            "rows_per_s_wall": spread([raw / r["wall_s"] for r in runs]),
            "rows_per_s_cpu": spread([raw / r["cpu_s"] for r in runs]),
            "peak_mib": spread([r["vm_hwm_mib"] for r in runs])}
        log.info("prepare %s: %s", name, results[name]["rows_per_s_cpu"])
    return results, dataset


# ---- 2. assembly -----------------------------------------------------------------------------------

ASSEMBLY_CONFIGS = (("grid", "cartesian"), ("distance", "polar"), ("distance", "polar_vr"))


def bench_assembly_all(ds, batch: int, seconds: float, repeats: int) -> dict[str, Any]:
    from trajpool.data.batch import FeatureConfig

    torch.set_num_threads(1)
    out = {}
    for nb, rep in ASSEMBLY_CONFIGS:
        runs = [bench_assembly(ds, FeatureConfig(rep, nb), batch, seconds) for _ in range(repeats)]
        out[f"{nb}/{rep}"] = {"wall": spread([r["wall"] for r in runs]), "cpu": spread([r["cpu"] for r in runs])}
    return out


# ---- 3. training step -----------------------------------------------------------------------------

def _setup(name: str, ds, maneuvers: bool | None = None):
    """Model (normalised on training samples) and its assembler, as ``trajpool.train`` builds them."""
    from trajpool.data.batch import BatchAssembler
    from trajpool.evaluate.evaluate import feature_config_for
    from trajpool.models import create_model
    from trajpool.models.normalization import feature_stats

    model = create_model(name, maneuvers=maneuvers)
    asm = BatchAssembler(ds, feature_config_for(model))
    idx = ds.split_indices("train")
    if getattr(model, "trainable", True):
        pick = np.sort(np.random.default_rng(0).permutation(idx)[:2000])
        model.set_normalization(*feature_stats(asm(pick)))
    return model, asm, idx


def training_step(model, opt, device_type: str = "cpu", bf16: bool = False) -> Callable[[Any], None]:
    """One optimizer step as ``trajpool.train`` runs it (NLL + maneuver loss, backward, clip 10, Adam),
    optionally under bfloat16 autocast; shared by this suite and ``gpu.py``."""
    from trajpool.train.loop import phase_loss

    def step(batch) -> None:
        with torch.autocast(device_type, dtype=torch.bfloat16, enabled=bf16):
            loss = phase_loss(model, batch, "nll", 1.0)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
    return step


def batch_indices(order: np.ndarray, batch_size: int) -> Callable[[int], np.ndarray]:
    """Step number → the ``batch_size`` sample indices of that step (wrapping around ``order``)."""
    def chunk(s: int) -> np.ndarray:
        lo = (s * batch_size) % max(len(order) - batch_size, 1)
        return order[lo:lo + batch_size]
    return chunk


def train_step_rate(name: str, ds, batch_size: int, steps: int, repeats: int, bf16: bool = False) -> dict[str, Any]:
    """Samples/s of the whole step with the loop's prefetch thread; data wait = time blocked on a batch.
    ``bf16``: forward and loss under CPU bfloat16 autocast (an option measured, not the default)."""
    from trajpool.train.loop import prefetched

    model, asm, idx = _setup(name, ds)
    model.train()
    step = training_step(model, torch.optim.Adam(model.parameters(), lr=1e-3), "cpu", bf16)
    chunk = batch_indices(np.random.default_rng(1).permutation(idx), batch_size)

    def run(start: int, n: int) -> tuple[float, float, float]:
        it = iter(prefetched(asm, (chunk(s) for s in range(start, start + n)), True))
        wait = 0.0
        w0, c0 = time.perf_counter(), time.process_time()
        for _ in range(n):
            t = time.perf_counter()
            batch = next(it)
            wait += time.perf_counter() - t
            step(batch)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        for _ in it:  # drain
            pass
        return wall, cpu, wait

    run(0, 2)  # warm-up
    res = [run(2 + r * steps, steps) for r in range(repeats)]
    n = steps * batch_size
    return {"wall": spread([n / w for w, _, _ in res]), "cpu": spread([n / c for _, c, _ in res]),
            "data_wait_fraction": spread([wt / w for w, _, wt in res])}


# ---- 4. inference ----------------------------------------------------------------------------------

def infer_latency(name: str, ds, agents: int, repeats: int) -> dict[str, Any]:
    """Milliseconds of one 9-mode forward (maneuvers on), float32 and bfloat16 autocast on CPU."""
    model, asm, idx = _setup(name, ds, maneuvers=True if name != "cv" else None)
    model.eval()
    batch = asm(np.sort(np.random.default_rng(2).choice(idx, agents, replace=False)))
    out: dict[str, Any] = {}
    with torch.inference_mode():
        ref = model(batch, modes="all")
        for label, ctx in (("fp32", None), ("bf16", "bf16")):
            wall, cpu = [], []
            for i in range(repeats + 2):
                with torch.autocast("cpu", dtype=torch.bfloat16, enabled=ctx is not None):
                    t, c = time.perf_counter(), time.process_time()
                    pred = model(batch, modes="all")
                    if i >= 2:
                        wall.append(1000 * (time.perf_counter() - t))
                        cpu.append(1000 * (time.process_time() - c))
            out[f"{label}_ms"], out[f"{label}_cpu_ms"] = spread(wall), spread(cpu)
            if ctx is not None:
                out["bf16_max_abs_mean_diff_m"] = float((pred.mean.float() - ref.mean).abs().max())
    return out


# ---- 5. FLOPs --------------------------------------------------------------------------------------

def _lstm(i: int, h: int, steps: int) -> float:
    return steps * 2.0 * 4 * h * (i + h)


def forward_flops(model, nbrs: float, slots: float) -> float:
    """Analytic multiply-add FLOPs (2 per MAC) of one sample's forward (modes="true"); ``nbrs`` real
    neighbours, ``slots`` padded neighbour slots (per-slot work the code does on padding too).
    Elementwise work (activations, gates, distributions) is left out: it is a few percent."""
    from trajpool.constants import FUT_LEN, HIST_LEN

    if not getattr(model, "trainable", True):
        return 0.0
    seqs = 1 + (nbrs if model.pooling.uses_neighbours else 0)
    e, enc = model.embed.out_features, model.encoder.hidden_size
    f = seqs * HIST_LEN * 2.0 * model.input_dim * e + seqs * _lstm(e, enc, HIST_LEN)
    f += 2.0 * enc * model.dyn.out_features
    p = model.pooling
    if hasattr(p, "conv1"):  # CSP: conv 3×3 on 13×3 → 11×1, conv (3,1) → 9×1
        c1, c2 = p.conv1, p.conv2
        f += 11 * 2.0 * c1.out_channels * c1.in_channels * 9 + 9 * 2.0 * c2.out_channels * c2.in_channels * 3
    elif hasattr(p, "mlp"):  # S-GAN / Polar max pooling, valid neighbours only
        f += nbrs * (2.0 * p.pos_embed.in_features * p.pos_embed.out_features
                     + 2.0 * p.mlp.in_features * p.mlp.out_features)
    elif getattr(p, "cell_fc", None) is not None:  # S-LSTM: FC on every neighbour slot
        f += slots * 2.0 * p.cell_fc.in_features * p.cell_fc.out_features
    dec = model.decoder
    f += 2.0 * 4 * dec.hidden_size * dec.input_size + _lstm(0, dec.hidden_size, FUT_LEN - 1)
    f += FUT_LEN * 2.0 * model.out.in_features * model.out.out_features
    if model.maneuvers:
        f += 2.0 * model.lat_head.in_features * 6
    return f


def matmul_peak(threads: int, n: int = 4096, repeats: int = 5) -> dict[str, Any]:
    """GFLOP/s of a large float32 matmul (the CPU's practical peak) with ``threads`` threads."""
    torch.set_num_threads(threads)
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    rates = []
    for _ in range(repeats):
        t = time.perf_counter()
        a @ b
        rates.append(2.0 * n**3 / (time.perf_counter() - t) / 1e9)
    return {"gflops": spread(rates), "n": n, "threads": threads}


def flops_table(ds, train: dict[str, Any], peak: dict[str, Any]) -> dict[str, Any]:
    from trajpool.models import create_model

    out = {}
    for name in TRAIN_MODELS:
        model = create_model(name)
        lo, hi = ds.neighbour_range(model.neighbourhood)
        cnt = np.asarray(hi) - np.asarray(lo)
        fwd = forward_flops(model, float(cnt.mean()), float(cnt.max()))
        row: dict[str, Any] = {"forward_mflop_per_sample": fwd / 1e6, "train_mflop_per_sample": 3 * fwd / 1e6,
                               "neighbours_per_sample": float(cnt.mean())}
        for key, r in train.get(name, {}).items():
            gflops = 3 * fwd * r["wall"]["median"] / 1e9
            row[f"{key}_gflops"] = gflops
            row[f"{key}_fraction_of_peak"] = gflops / peak["gflops"]["median"]
        out[name] = row
    return out


# ---- report ------------------------------------------------------------------------------------------

def _m(s: dict[str, float], fmt: str = ",.0f") -> str:
    return f"{s['median']:{fmt}} ({s['min']:{fmt}}–{s['max']:{fmt}})"


def markdown(res: dict[str, Any]) -> str:
    mc = res["machine"]
    lines = ["# trajpool benchmark results", "",
             f"{mc['cpu_model']}, {mc['cores']} cores, flags {' '.join(mc['flags'])}; python {mc['python']}, "
             f"torch {mc['torch']}, numpy {mc['numpy']}; {res['settings']['threads']} threads for training/"
             f"inference, flush_denormal={res['settings']['flush_denormal']}; load average "
             f"{mc['load_average_start']} at the start, {mc.get('load_average_end')} at the end. "
             "Each cell: median (min–max) of the runs; CPU = per CPU-second (all threads).", ""]
    if "prepare" in res:
        lines += ["## prepare (raw NGSIM text → dataset)", "",
                  "| input | raw rows | samples | rows/s wall | rows/s CPU | peak memory MiB |",
                  "|---|---|---|---|---|---|"]
        for name, r in res["prepare"].items():
            lines.append(f"| {name} ({len(r['inputs'])} files) | {r['raw_rows']:,} | {r['samples']:,} | "
                         f"{_m(r['rows_per_s_wall'])} | {_m(r['rows_per_s_cpu'])} | {_m(r['peak_mib'])} |")
        lines.append("")
    if "assembly" in res:
        lines += [f"## batch assembly (batch {res['settings']['batch']}, one core), samples/s", "",
                  "| neighbourhood/representation | wall | CPU |", "|---|---|---|"]
        lines += [f"| {k} | {_m(v['wall'])} | {_m(v['cpu'])} |" for k, v in res["assembly"].items()]
        lines.append("")
    if "train" in res:
        lines += ["## training step (assembly + forward + backward + Adam), samples/s", "",
                  "| model | batch | wall | CPU | data wait |", "|---|---|---|---|---|"]
        for name, per in res["train"].items():
            for key, r in per.items():
                label = key.removeprefix("batch_").replace("_bf16", " (bf16 autocast)")
                lines.append(f"| {name} | {label} | {_m(r['wall'])} | {_m(r['cpu'])} | "
                             f"{_m(r['data_wait_fraction'], '.1%')} |")
        lines.append("")
    if "denormal_check" in res:
        d = res["denormal_check"]
        lines += [f"flush-to-zero check, sgan batch 128 samples/s (CPU): denormals flushed "
                  f"{_m(d['sgan_batch_128_flush_on']['cpu'])}, not flushed "
                  f"{_m(d['sgan_batch_128_flush_off']['cpu'])}", ""]
    if "infer" in res:
        lines += ["## inference, 9 modes, ms (float32 / bfloat16 autocast)", "",
                  "| model | agents | fp32 wall | fp32 CPU | bf16 wall | max Δmean bf16 (m) |",
                  "|---|---|---|---|---|---|"]
        for name, per in res["infer"].items():
            for agents, r in per.items():
                lines.append(f"| {name} | {agents} | {_m(r['fp32_ms'], '.2f')} | {_m(r['fp32_cpu_ms'], '.2f')} | "
                             f"{_m(r['bf16_ms'], '.2f')} | {r.get('bf16_max_abs_mean_diff_m', 0):.3g} |")
        lines.append("")
    if "flops" in res:
        pk = res["peak"]
        lines += [f"## FLOPs (analytic; training = 3 × forward) vs the measured peak {_m(pk['gflops'])} GFLOP/s "
                  f"(float32 {pk['n']}² matmul, {pk['threads']} threads)", "",
                  "| model | neighbours | forward MFLOP/sample | train GFLOP/s @128 | of peak | @1024 | of peak |",
                  "|---|---|---|---|---|---|---|"]
        for name, r in res["flops"].items():
            def g(key: str, r: dict = r) -> str:
                return fmt(r.get(key), 1)

            def fr(key: str, r: dict = r) -> str:
                return f"{r[key]:.1%}" if key in r else "—"
            lines.append(f"| {name} | {r['neighbours_per_sample']:.1f} | {r['forward_mflop_per_sample']:.2f} | "
                         f"{g('batch_128_gflops')} | {fr('batch_128_fraction_of_peak')} | {g('batch_1024_gflops')} | "
                         f"{fr('batch_1024_fraction_of_peak')} |")
        lines.append("")
    if "scene" in res:
        from scene_latency import markdown as scene_markdown

        lines += ["## scene latency (scene_latency.py)", "", *scene_markdown(res["scene"])[4:], ""]
    return "\n".join(lines)


# ---- main ------------------------------------------------------------------------------------------

SECTIONS = ("prepare", "assembly", "train", "infer", "flops", "scene")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a small scene, one short run each (~1–2 minutes)")
    p.add_argument("--out", type=Path, default=HERE / "results", help="folder for results.json / results.md")
    p.add_argument("--work", type=Path, default=Path("/tmp/trajpool-bench-suite"),
                   help="folder for generated inputs and datasets (reused between runs)")
    p.add_argument("--threads", type=int, default=2, help="torch threads for training and inference")
    p.add_argument("--repeats", type=int, default=None, help="runs per figure (default 3; 1 with --quick)")
    p.add_argument("--sections", nargs="+", choices=SECTIONS, default=list(SECTIONS))
    p.add_argument("--models", nargs="+", default=None, help="restrict training/inference to these models")
    p.add_argument("--dataset", type=Path, default=None, help="use this prepared dataset (skips prepare's output)")
    p.add_argument("--no-bf16", action="store_true", help="skip the bfloat16-autocast training measurements")
    p.add_argument("--no-keep-memory", action="store_true", help="leave glibc's malloc thresholds as they are")
    p.add_argument("--phase", nargs="+", help=argparse.SUPPRESS)  # internal: one prepare in a child process
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    logging.getLogger("trajpool").setLevel(logging.WARNING)
    if args.phase:
        print(json.dumps(phase_prepare(Path(args.phase[1]), [Path(x) for x in args.phase[2:]])))
        return 0
    from trajpool.data.dataset import open_dataset
    from trajpool.runtime import configure_cpu

    quick, repeats = args.quick, args.repeats or (1 if args.quick else 3)
    args.work.mkdir(parents=True, exist_ok=True)
    configure_cpu(flush_denormal=True, keep_memory=not args.no_keep_memory)
    res: dict[str, Any] = {"machine": machine(),
                           "settings": {"quick": quick, "repeats": repeats, "threads": args.threads, "batch": 128,
                                        "flush_denormal": True, "keep_memory": not args.no_keep_memory}}
    dataset = args.dataset
    if "prepare" in args.sections:
        res["prepare"], made = bench_prepare(args.work, quick, repeats)
        dataset = dataset or made
    if dataset is None and set(args.sections) & {"assembly", "train", "infer", "flops"}:  # scene makes its own
        made = args.work / "dataset-scene"
        if not (made / "meta.json").exists():
            _child("prepare", str(made), *map(str, next(iter(scene_inputs(args.work, quick).values()))))
        dataset = made
    ds = open_dataset(dataset) if dataset is not None else None
    if ds is not None:
        res["dataset"] = {"path": str(dataset), "samples": int(ds.num_samples),
                          "neighbours_per_sample": ds.summary()["neighbours_per_sample"]}
    if "assembly" in args.sections:
        res["assembly"] = bench_assembly_all(ds, 128, 0.5 if quick else 2.0, repeats)
        log.info("assembly: %s", {k: round(v["cpu"]["median"]) for k, v in res["assembly"].items()})
    torch.set_num_threads(args.threads)
    if "train" in args.sections or "flops" in args.sections:
        res["train"] = {}
        for name in [m for m in TRAIN_MODELS if not args.models or m in args.models]:
            res["train"][name] = {}
            for b, steps in ((128, 6 if quick else 30), (1024, 2 if quick else 6)):
                res["train"][name][f"batch_{b}"] = train_step_rate(name, ds, b, steps, repeats)
            if not args.no_bf16:
                res["train"][name]["batch_128_bf16"] = train_step_rate(name, ds, 128, 6 if quick else 30, repeats,
                                                                       bf16=True)
            log.info("train %s: %s", name, {k: round(v["wall"]["median"]) for k, v in res["train"][name].items()})
    if "train" in args.sections and (not args.models or "sgan" in args.models):
        # flush-to-zero check (the reference code's S-GAN step was 4x slower with denormals)
        torch.set_flush_denormal(False)
        res["denormal_check"] = {"sgan_batch_128_flush_off": train_step_rate("sgan", ds, 128, 6 if quick else 30,
                                                                             repeats),
                                 "sgan_batch_128_flush_on": res["train"]["sgan"]["batch_128"]}
        torch.set_flush_denormal(True)
    if "infer" in args.sections:
        res["infer"] = {}
        for name in [m for m in INFER_MODELS if not args.models or m in args.models]:
            res["infer"][name] = {str(a): infer_latency(name, ds, a, (3 if quick else 20) if a < 1024 else
                                                        (1 if quick else 5)) for a in (1, 64, 1024)}
            log.info("infer %s 64 agents: %.2f ms", name, res["infer"][name]["64"]["fp32_ms"]["median"])
    if "flops" in args.sections:
        res["peak"] = matmul_peak(args.threads, 2048 if quick else 4096)
        res["flops"] = flops_table(ds, res.get("train", {}), res["peak"])
    if "scene" in args.sections:
        from scene_latency import run_all

        res["scene"] = run_all([10, 50] if quick else [10, 50, 100, 200], sorted({1, args.threads}),
                               [m for m in ("polar_vr", "csp") if not args.models or m in args.models] or ["polar_vr"],
                               5 if quick else 30, 2 if quick else 5, 8.0 if quick else 30.0, 100, True)
        torch.set_num_threads(args.threads)
    res["machine"]["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(res, indent=2) + "\n")
    (args.out / "results.md").write_text(markdown(res))
    log.info("wrote %s and %s", args.out / "results.json", args.out / "results.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
