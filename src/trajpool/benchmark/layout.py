"""The benchmark folder's layout (``trajpool.benchmark``): where runs, results and errors lie. Written
by the benchmark, read by the report and ``scripts/compare_benchmarks.py``: the one place that
spells its paths."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from trajpool.errors import TrajpoolError
from trajpool.evaluate.samples import SampleErrors

if TYPE_CHECKING:
    from trajpool.benchmark.spec import BenchmarkSpec


def run_dir(spec: BenchmarkSpec, variant: str, seed: int) -> Path:
    base = Path(spec.out) / "runs" / variant
    return base / f"seed{seed}" if spec.seed_dirs else base


def ensemble_name(variant: str, members: int) -> str:
    """The result name of the ensemble of ``members`` seeds of ``variant``: ``polar_vr_ens3``."""
    return f"{variant}_ens{members}"


def results_folders(out: str | Path) -> dict[str, Path]:
    """{set: results folder} of a benchmark folder: "test" (its own test split, ``results/``) and
    each cross-scene set (``cross/<set>/results/``) that exists."""
    out = Path(out)
    sets = {"test": out / "results"}
    cross = out / "cross"
    if cross.is_dir():
        sets.update({d.name: d / "results" for d in sorted(cross.iterdir()) if (d / "results").is_dir()})
    return sets


def result_paths(results_dir: Path, variant: str, seed: int | None = None) -> tuple[Path, Path]:
    """(evaluation JSON, per-sample errors) of ``variant`` in one results folder: the variant's own
    (a baseline, a single seed, or the seeds combined), or one training seed's (``per_seed/``)."""
    stem = results_dir / "per_seed" / variant / f"seed{seed}" if seed is not None else results_dir / variant
    return Path(f"{stem}.json"), Path(f"{stem}.errors.npz")


def variant_errors(results_dir: Path, variant: str) -> list[SampleErrors]:
    """The per-sample errors of each training seed of ``variant`` in one results
    folder, in seed order; one for a baseline or a single seed."""
    per_seed = sorted((results_dir / "per_seed" / variant).glob("seed*.errors.npz"),
                      key=lambda p: int(p.name[len("seed"):].split(".")[0]))
    if per_seed:
        return [SampleErrors.load(p) for p in per_seed]
    single = result_paths(results_dir, variant)[1]
    if single.is_file():
        return [SampleErrors.load(single)]
    raise TrajpoolError(f"{results_dir}: no errors of {variant!r} (per_seed/{variant}/seed*.errors.npz or "
                        f"{variant}.errors.npz); was it in the benchmark's --models?")
