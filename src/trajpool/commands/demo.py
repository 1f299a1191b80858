"""``trajpool demo [--quick] [--out DIR]``: from nothing to results on the built-in simulated data.

simulate both scenes (SUMO) → prepare one dataset → benchmark (every paper variant + baselines, same
budget) → report. Each stage is skipped when its output already exists for the same settings, so a
re-run (or a run after an interruption) only does what is missing; the benchmark itself reuses
finished runs. Folders are named by their settings, so ``--quick`` and the full demo never mix.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

log = logging.getLogger("trajpool.demo")

SCENES = ("us101", "i80")
SEED = 7


@dataclass(frozen=True)
class Budget:
    minutes: float  # recorded minutes per scene
    max_steps: int  # optimizer steps per model at most (the epochs below normally end first)
    stride: int  # every k-th frame a training (and validation) sample
    epochs: int  # split MSE : NLL as the recipe (2 → 1 + 1, 3 → 2 + 1)
    eval_stride: int  # every k-th frame a test sample
    val_stride: int  # every k-th frame a validation sample (validation runs once per epoch)


# Sized for a 2-core laptop CPU so that the epochs end before ``max_steps`` (the NLL epoch, which
# trains the maneuver heads, must run): quick ≈ 2 × 70 steps per model, full ≈ 2 × 360 (≈ 25 min in all).
QUICK = Budget(minutes=2.0, max_steps=200, stride=25, epochs=2, eval_stride=40, val_stride=60)
FULL = Budget(minutes=10.0, max_steps=1000, stride=25, epochs=2, eval_stride=20, val_stride=40)

# The demo's models predict a correction to the constant-velocity extrapolation (``anchor=cv``, an
# option beyond the paper): at a CPU budget of minutes per model the paper's parameterisation does not
# yet beat constant velocity (on the 15-min scenes, 2 × 671 steps: Polar-Vr 3.86 m vs CV 4.31 m at 5 s
# without the anchor, 3.35 m with it). ``trajpool benchmark`` itself keeps the paper's default.
MODEL_OVERRIDES = ("model_args.anchor=cv",)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true",
                        help=f"a few minutes: {QUICK.minutes:g} simulated min per scene, {QUICK.epochs} short epochs "
                             f"per model (default: {FULL.minutes:g} min per scene, {FULL.epochs} epochs, ~25 min)")
    parser.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    parser.add_argument("--max-steps", type=int, default=None, help="override the optimizer steps per model")
    parser.add_argument("--minutes", type=float, default=None, help="override the simulated minutes per scene")


def _simulate(budget: Budget, sim_dir: Path) -> list[Path]:
    """The NGSIM text file of each scene, simulated unless a file with the same options exists."""
    from trajpool.sim.simulate import output_stem, simulate

    files = []
    for scene in SCENES:
        stem = output_stem(scene, SEED)
        path, sidecar = sim_dir / f"{stem}.txt", sim_dir / f"{stem}.json"
        if path.exists() and sidecar.exists():
            meta = json.loads(sidecar.read_text())
            if float(meta.get("options", {}).get("minutes", -1)) == budget.minutes:
                log.info("demo: reusing %s", path)
                files.append(path)
                continue
        log.info("demo: simulating %s for %g min (seed %d)", scene, budget.minutes, SEED)
        files.append(simulate(scene, sim_dir, minutes=budget.minutes, seed=SEED).path)
    return files


def _prepare(files: list[Path], data_dir: Path) -> Path:
    from trajpool.data.store import prepare

    if (data_dir / "meta.json").exists():
        log.info("demo: reusing dataset %s", data_dir)
        return data_dir
    log.info("demo: preparing %s", data_dir)
    return prepare(files, data_dir)


def benchmark_argv(data: Path, out: Path, budget: Budget) -> list[str]:
    """``trajpool benchmark`` arguments: the budget flags its parser offers (it owns their meaning)."""
    from trajpool.commands import benchmark

    parser = argparse.ArgumentParser()
    benchmark.configure(parser)
    known = {s for a in parser._actions for s in a.option_strings}
    argv = ["benchmark", "--data", str(data), "--out", str(out)]
    for flag, value in (("--max-steps", budget.max_steps), ("--stride", budget.stride), ("--epochs", budget.epochs),
                        ("--eval-stride", budget.eval_stride), ("--seed", SEED)):
        if flag in known:
            argv += [flag, str(value)]
    argv.append(f"val_stride={budget.val_stride}")  # a TrainConfig override, passed to every model
    argv.extend(MODEL_OVERRIDES)
    return argv


def headline(bench: Path) -> str:
    """The benchmark's Table II (overall and keep) as Markdown, else an overall RMSE table from the results."""
    for name in ("table2.md", "tables.md"):
        if (bench / name).exists():
            return (bench / name).read_text()
    from trajpool.report.build import discover, rmse_table

    runs, _ = discover(bench)
    header, rows = rmse_table({r.label: r.evaluation for r in runs if r.evaluation is not None}, "overall")
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def screenshot(html: Path, png: Path) -> Path | None:
    """A PNG of the report's first screen by headless Chromium, when installed (for the README)."""
    import shutil
    import subprocess
    import tempfile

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


def run(args: argparse.Namespace) -> int:
    from trajpool.cli import main as cli_main
    from trajpool.errors import TrajpoolError
    from trajpool.report.build import write_report

    base = QUICK if args.quick else FULL
    budget = Budget(minutes=args.minutes or base.minutes, max_steps=args.max_steps or base.max_steps,
                    stride=base.stride, epochs=base.epochs, eval_stride=base.eval_stride, val_stride=base.val_stride)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    tag = f"{budget.minutes:g}min"
    files = _simulate(budget, out / f"sim-{tag}")
    data = _prepare(files, out / f"data-{tag}")
    overrides = "".join("-" + o.rsplit(".", 1)[-1].replace("=", "-") for o in MODEL_OVERRIDES)  # -anchor-cv
    bench = out / f"bench-{tag}-s{budget.stride}e{budget.epochs}m{budget.max_steps}{overrides}"
    argv = benchmark_argv(data, bench, budget)
    log.info("demo: trajpool %s", " ".join(argv))
    rc = cli_main(argv)
    if rc != 0:
        raise TrajpoolError(f"benchmark failed (exit code {rc}); re-run the demo to continue where it stopped")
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
