"""``trajpool demo [--quick] [--out DIR]``: from nothing to results on the built-in simulated data.

simulate the scenes (SUMO) → prepare one dataset → benchmark (every variant of trajpool's recipe,
``configs/trajpool/``: the paper's variants + baselines, same budget, ``trajpool.benchmark.run_benchmark``)
→ report. ``--benchmark`` is the built-in benchmark:
more scene minutes and three training seeds, for tables with enough lane changes and a spread. Each
stage is skipped when its output already exists for the same settings and was made by the current
code and data versions (``trajpool.versions``; anything older is rebuilt), so a re-run (or a run after
an interruption) only does what is missing; the benchmark itself reuses finished runs. Folders are
named by their settings, so ``--quick`` and the full demo never mix.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from trajpool.cli import positive_int
from trajpool.errors import InputError, TrajpoolError

if TYPE_CHECKING:
    from trajpool.data.build import SplitMethod

log = logging.getLogger("trajpool.demo")

SCENES = ("us101", "i80")
SEED = 7


@dataclass(frozen=True)
class Budget:
    minutes: float  # recorded minutes per scene
    max_steps: int  # optimizer steps per model at most (the epochs below normally end first)
    stride: int  # every k-th frame a training (and validation) sample
    epochs: int  # split MSE : NLL as the recipe (2 → 1 + 1, 3 → 2 + 1)
    eval_stride: int  # every k-th frame a *keep* test sample (every lane-change sample is evaluated)
    val_stride: int  # every k-th frame a validation sample (validation runs once per epoch)
    scenes: tuple[tuple[str, int], ...] = tuple((s, SEED) for s in SCENES)  # (scene, simulation seed)
    train_seeds: tuple[int, ...] = (SEED,)  # one run per variant and seed
    bootstrap: int = 1000  # resamples of the intervals and paired tests
    split: SplitMethod = "vehicle"  # the dataset's split method (``PrepareConfig.split``)
    # cross-scene sets, evaluated but never trained on: (scene, seed, demand scale, lane-change model);
    # the reported ones are sealed (``SEALED_SETS``), ``--development`` evaluates the development ones
    cross_scenes: tuple[tuple[str, int, float, str], ...] = ()
    cross_minutes: float = 10.0


# Sized for a 2-core laptop CPU so that the epochs end before ``max_steps`` (the NLL epoch, which
# trains the maneuver heads, must run): quick ≈ 2 × 70 steps per model, full 2 × 611 at stride 12
# (at lr 3e-3 twice stride 25's 2 × 292 steps paid on every set, three seeds: CSP × CV at 5 s 0.70 /
# 0.91 / 0.82 → 0.64 / 0.86 / 0.73 in distribution / stop-and-go US-101 / free-flow I-80, Polar-Vr
# 0.61 / 0.83 / 0.75 → 0.59 / 0.80 / 0.75; docs/generalisation.md "The learning curve").
QUICK = Budget(minutes=2.0, max_steps=200, stride=25, epochs=2, eval_stride=40, val_stride=60, bootstrap=200)
FULL = Budget(minutes=10.0, max_steps=2000, stride=12, epochs=2, eval_stride=20, val_stride=40)
# The built-in benchmark (``trajpool demo --benchmark``): four 15-minute scenes (US-101 and I-80, each
# with simulation seeds 7 and 8) and the random-vehicle split (72/10/18 of the vehicles, no vehicle in
# two splits: the paper's protocol without its leak), so that the test split holds over 100 distinct
# vehicles with a left, a right and a merge change each (measured: 105 / 173 / 165). Deo's split by
# vehicle id puts the recordings' last vehicles in test, whose tracks the recording end cuts short: on
# three of these scenes it held 44 left-change vehicles. Three training seeds per variant give the
# spread; each model trains 2 epochs of ~1,100 steps (stride 25: at the recipe's lr 3e-3 twice the
# steps of stride 50 made every model but the polar ones better off the training scenes, docs/generalisation.md
# "The learning curve"; about 1 h 40 min of training and evaluation on a 2-core laptop CPU). Twice that
# again (stride 12, --max-steps 5000) is still better for Polar-Vr and CSP on every set, but doubles
# the training: the budget is held to a few CPU-hours, so that is a flag, not the default.
# The cross-scene sets differ from every training scene in seed, demand (US-101 at 1.3× its flows:
# stop-and-go; I-80 at 0.7×: free flow) and lane-change model (LC2013, lane-centred, against SL2015's
# sub-lane motion in training); all their samples are test samples (``split=test``), their lane map the
# training data's (the same roads). A sealed protocol (docs/results.md "Protocol"): options are chosen on
# the validation split and the DEVELOPMENT sets (seeds 21, 22: every choice of trajpool's recipe was made
# on them); the benchmark reports on the SEALED sets, the same settings with seeds fixed here (41, 42),
# never used for a choice.
DEVELOPMENT_SETS = (("us101", 21, 1.3, "lc2013"), ("i80", 22, 0.7, "lc2013"))
SEALED_SETS = (("us101", 41, 1.3, "lc2013"), ("i80", 42, 0.7, "lc2013"))
BENCHMARK = Budget(minutes=15.0, max_steps=2400, stride=25, epochs=2, eval_stride=50, val_stride=100,
                   scenes=tuple((s, seed) for seed in (7, 8) for s in SCENES), train_seeds=(0, 1, 2),
                   split="random_vehicle", cross_scenes=SEALED_SETS)

# The demo's recipe: the paper's models and losses with six departures, each chosen by measurement
# (configs/trajpool/: recipe.toml says why each one). ``trajpool benchmark`` keeps the paper's (configs/paper/).
RECIPE = "trajpool"


def configure(parser: argparse.ArgumentParser) -> None:
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true",
                      help=f"a few minutes: {QUICK.minutes:g} simulated min per scene, {QUICK.epochs} short epochs "
                           f"per model (default: {FULL.minutes:g} min per scene, {FULL.epochs} epochs, ~20 min on 2 "
                           "cores)")
    mode.add_argument("--benchmark", action="store_true",
                      help=f"the built-in benchmark: {len(BENCHMARK.scenes)} scenes of {BENCHMARK.minutes:g} min, "
                           f"training seeds {','.join(map(str, BENCHMARK.train_seeds))} (hours on a laptop CPU)")
    parser.add_argument("--out", default=None, help="output folder (default out/demo; out/benchmark with --benchmark)")
    parser.add_argument("--max-steps", type=int, default=None,
                        help="override the optimizer steps per model (default: the budget's: "
                             f"{FULL.max_steps}, {QUICK.max_steps} with --quick, {BENCHMARK.max_steps} with "
                             "--benchmark)")
    parser.add_argument("--stride", type=int, default=None, metavar="K",
                        help="override the training sample stride (e.g. --benchmark --stride 12 --max-steps 5000: "
                             "twice the benchmark's steps, docs/generalisation.md \"The learning curve\"; default: "
                             f"the budget's: {FULL.stride}, {QUICK.stride} with --quick, {BENCHMARK.stride} with "
                             "--benchmark)")
    parser.add_argument("--minutes", type=float, default=None,
                        help="override the simulated minutes per scene (default: the budget's: "
                             f"{FULL.minutes:g}, {QUICK.minutes:g} with --quick, {BENCHMARK.minutes:g} with "
                             "--benchmark)")
    parser.add_argument("--threads", type=positive_int, default=None, metavar="N",
                        help="torch threads per model (default: all free cores; 1 leaves a core to other work "
                             "without slowing the training, docs/performance.md)")
    parser.add_argument("--no-ensemble", action="store_true",
                        help="with --benchmark: skip the deep ensembles of each variant's seeds (their evaluation "
                             "is a third of the benchmark's time; a later run without the flag adds them and "
                             "reuses the rest)")
    parser.add_argument("--development", action="store_true",
                        help="with --benchmark: evaluate on the development cross-scene sets (seeds "
                             f"{', '.join(str(s[1]) for s in DEVELOPMENT_SETS)}), the ones to make choices on, "
                             "instead of the sealed ones it reports (seeds "
                             f"{', '.join(str(s[1]) for s in SEALED_SETS)})")


def _simulate_scene(scene: str, seed: int, minutes: float, sim_dir: Path, demand_scale: float = 1.0,
                    lc_model: str = "sl2015") -> Path:
    """The NGSIM text file of one scene, simulated unless a file with the same options exists."""
    # heavy imports when the command runs (trajpool --help stays fast)
    from trajpool.sim.run import lane_change_duration
    from trajpool.sim.simulate import output_stem, simulate

    stem = output_stem(scene, seed)
    path, sidecar = sim_dir / f"{stem}.txt", sim_dir / f"{stem}.json"
    if path.exists() and sidecar.exists():
        opts = json.loads(sidecar.read_text()).get("options", {})
        # an LC2013 file from before lc_duration was simulated with instantaneous lane changes (0 s)
        old_duration = None if opts.get("lc_model", "sl2015") == "sl2015" else 0.0
        if (float(opts.get("minutes", -1)), float(opts.get("demand_scale", 1.0)), opts.get("lc_model", "sl2015"),
                opts.get("lc_duration_s", old_duration)) == (minutes, demand_scale, lc_model,
                                                             lane_change_duration(lc_model)):
            log.info("demo: reusing %s", path)
            return path
    log.info("demo: simulating %s for %g min (seed %d, demand ×%g, %s)", scene, minutes, seed, demand_scale, lc_model)
    return simulate(scene, sim_dir, minutes=minutes, seed=seed, demand_scale=demand_scale, lc_model=lc_model).path


def _simulate(budget: Budget, sim_dir: Path) -> list[Path]:
    """The NGSIM text file of each training scene of the budget."""
    return [_simulate_scene(scene, seed, budget.minutes, sim_dir) for scene, seed in budget.scenes]


def _cross_sets(budget: Budget, out: Path, lane_map: Path) -> list[Path]:
    """One prepared dataset (all samples test, the training data's ``lane_map``) per cross-scene set."""
    sets = []
    for scene, seed, demand, lc_model in budget.cross_scenes:
        path = _simulate_scene(scene, seed, budget.cross_minutes, out / "cross-sim", demand, lc_model)
        sets.append(_prepare([path], out / f"cross-{scene}-s{seed}-d{demand:g}-{lc_model}", split="test",
                             lane_map=lane_map))
    return sets


def _prepare(files: list[Path], data_dir: Path, split: SplitMethod = "vehicle", lane_map: Path | None = None) -> Path:
    """The dataset of ``files``: reused when it was made by the current data versions with the same
    split (and lane map) from the files as they are now, else rebuilt."""
    # heavy imports when the command runs (trajpool --help stays fast)
    from trajpool.data.build import PrepareConfig
    from trajpool.data.dataset import open_dataset
    from trajpool.data.prepare import prepare

    if (data_dir / "meta.json").exists():
        try:
            ds = open_dataset(data_dir)
            given = str(lane_map.resolve()) if lane_map is not None else None
            stale = ds.stale_versions() + ([f"split {ds.config.split}"] if ds.config.split != split else []) \
                + [f"input {p} changed" for p in ds.changed_inputs()] \
                + (["another lane map"] if (ds.meta.get("lane_map") or {}).get("given") != given else [])
        except InputError as exc:  # an older format or a damaged folder: the demo owns it, rebuild
            stale = [str(exc)]
        if not stale:
            log.info("demo: reusing dataset %s", data_dir)
            return data_dir
        log.info("demo: dataset %s is out of date (%s); preparing it again", data_dir, ", ".join(stale))
    log.info("demo: preparing %s", data_dir)
    given = str(lane_map.resolve()) if lane_map is not None else ""
    return prepare(files, data_dir, config=PrepareConfig(split=split, lane_map=given))


def benchmark_spec(data: Path, out: Path, budget: Budget, test_data: tuple[Path, ...] = (),
                   threads: int | None = None, ensemble: bool = True):
    """The benchmark of the demo's budget; the demo owns its folders, so stale runs are retrained. With
    several seeds it also evaluates each variant's seeds as one deep ensemble (unless ``--no-ensemble``)."""
    # heavy imports when the command runs (trajpool --help stays fast)
    from trajpool.benchmark import BenchmarkSpec

    seeds = budget.train_seeds
    return BenchmarkSpec(data=str(data), out=str(out), recipe=RECIPE, seeds=seeds, seed_dirs=len(seeds) > 1,
                         ensemble=ensemble and len(seeds) > 1, epochs=budget.epochs, max_steps=budget.max_steps,
                         stride=budget.stride, eval_stride=budget.eval_stride, bootstrap=budget.bootstrap,
                         overrides=(f"val_stride={budget.val_stride}",), on_stale="rebuild", threads=threads,
                         test_data=tuple(str(p) for p in test_data),
                         command="trajpool " + " ".join(sys.argv[1:]) if len(sys.argv) > 1 else "(python API)")


def headline(bench: Path) -> str:
    """The benchmark's Table II (overall and keep) as Markdown, else an overall RMSE table from the results."""
    for name in ("table2.md", "tables.md"):
        if (bench / name).exists():
            return (bench / name).read_text()
    # heavy imports when the command runs (trajpool --help stays fast)
    from trajpool.report.build import discover, rmse_table

    runs, _ = discover(bench)
    header, rows = rmse_table({r.label: r.evaluation for r in runs if r.evaluation is not None}, "overall")
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def screenshot(html: Path, png: Path) -> Path | None:
    """A PNG of the report's first screen by headless Chromium, when installed (for the README)."""
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        return None
    with tempfile.TemporaryDirectory(prefix="trajpool-chromium-") as profile:
        cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--no-first-run", f"--user-data-dir={profile}",
               "--virtual-time-budget=5000", "--window-size=1280,1600", f"--screenshot={png}",
               html.resolve().as_uri()]
        try:
            subprocess.run(cmd, capture_output=True, timeout=120, check=True)
        except (subprocess.SubprocessError, OSError) as exc:
            log.warning("demo: no screenshot (%s)", exc)
            return None
    return png if png.exists() else None


def budget_from_args(args: argparse.Namespace) -> Budget:
    """The budget of ``--quick`` / ``--benchmark`` / the default, with the command line's overrides;
    checked before anything is simulated."""
    base = QUICK if args.quick else BENCHMARK if args.benchmark else FULL
    stride = base.stride if args.stride is None else args.stride
    minutes = base.minutes if args.minutes is None else args.minutes
    max_steps = base.max_steps if args.max_steps is None else args.max_steps
    if stride < 1:
        raise TrajpoolError(f"--stride must be ≥ 1, got {stride}")
    if not minutes > 0:
        raise TrajpoolError(f"--minutes must be > 0 (simulated minutes per scene), got {minutes:g}")
    if max_steps < 1:
        raise TrajpoolError(f"--max-steps must be ≥ 1, got {max_steps}")
    budget = replace(base, minutes=minutes, max_steps=max_steps, stride=stride)
    if getattr(args, "development", False):
        if not budget.cross_scenes:
            raise TrajpoolError("--development evaluates the development cross-scene sets of --benchmark; "
                                "give --benchmark too")
        budget = replace(budget, cross_scenes=DEVELOPMENT_SETS)
    return budget


def run(args: argparse.Namespace) -> int:
    # heavy imports when the command runs (trajpool --help stays fast)
    from trajpool.benchmark import run_benchmark
    from trajpool.data.dataset import LANE_MAP_FILE
    from trajpool.recipes import find_recipe
    from trajpool.report.build import write_report

    budget = budget_from_args(args)
    out = Path(args.out or ("out/benchmark" if args.benchmark else "out/demo"))
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    tag = f"{budget.minutes:g}min" + (f"x{len(budget.scenes)}" if len(budget.scenes) != len(SCENES) else "")
    files = _simulate(budget, out / f"sim-{budget.minutes:g}min")
    data = _prepare(files, out / f"data-{tag}", budget.split)
    cross = _cross_sets(budget, out, data / LANE_MAP_FILE)
    # named by the recipe's settings too: a run of a former recipe is never reused (the reuse check compares
    # the budget, not every setting)
    recipe = f"-{RECIPE}-{find_recipe(RECIPE).digest()}"
    seeds = f"-seeds{len(budget.train_seeds)}" if len(budget.train_seeds) > 1 else ""
    bench = out / f"bench-{tag}-s{budget.stride}e{budget.epochs}m{budget.max_steps}{recipe}{seeds}"
    spec = benchmark_spec(data, bench, budget, tuple(cross), threads=args.threads, ensemble=not args.no_ensemble)
    log.info("demo: benchmark into %s", bench)
    run_benchmark(spec)
    report = write_report(bench, out / "report", data=data)
    (out / "demo.json").write_text(json.dumps({"budget": asdict(budget), "data": str(data), "benchmark": str(bench),
                                               "report": str(report), "seconds": time.perf_counter() - t0},
                                              indent=2) + "\n")
    shot = screenshot(report, report.parent / "screenshot.png")
    print(headline(bench))
    print(f"report: {report.resolve()}")
    if shot is not None:
        print(f"screenshot: {shot.resolve()}")
    print(f"demo finished in {(time.perf_counter() - t0) / 60:.1f} min (outputs in {out})")
    return 0
