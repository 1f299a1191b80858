"""The benchmark folder's layout (``trajpool.benchmark``): where runs, results and errors lie. Written
by the benchmark, read by the report and ``scripts/compare_benchmarks.py``: the one place that
spells its paths."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

from trajpool.errors import TrajpoolError
from trajpool.evaluate.samples import SampleErrors
from trajpool.train.run import portable_path, recorded_path, same_path

if TYPE_CHECKING:
    from trajpool.benchmark.spec import BenchmarkSpec


def run_dir(spec: BenchmarkSpec, variant: str, seed: int) -> Path:
    base = Path(spec.out) / "runs" / variant
    return base / f"seed{seed}" if spec.seed_dirs else base


def recorded_paths(out: str | Path, data: str | Path, checkpoints: Sequence[str | Path] = ()) -> dict[str, Any]:
    """An evaluation's ``"paths"`` entry: its dataset and checkpoints relative to the benchmark folder
    ``out`` (``train.run.portable_path``; the dataset's absolute path beside it), so that a benchmark folder
    moved or copied with its datasets reuses what it evaluated (``same_dataset``, ``same_checkpoints``)."""
    return {"data": portable_path(data, out), "data_absolute": str(Path(data).absolute()),
            "checkpoints": [portable_path(c, out) for c in checkpoints]}


def same_dataset(result: dict[str, Any], out: str | Path, data: str | Path) -> bool:
    """Whether ``result`` (an evaluation in the benchmark folder ``out``) was made on the dataset ``data``:
    by its recorded ``paths``, or for one written before them, by the path as given."""
    paths = result.get("paths")
    if not isinstance(paths, dict) or not isinstance(paths.get("data"), str):
        return result.get("data") == str(data)
    return same_path(recorded_path(paths["data"], out, paths.get("data_absolute")), data)


def same_checkpoints(result: dict[str, Any], out: str | Path, checkpoints: Sequence[str | Path]) -> bool:
    """Whether ``result``'s ensemble members (``paths.checkpoints``, relative to ``out``) are ``checkpoints``."""
    paths = result.get("paths")
    if not isinstance(paths, dict) or not isinstance(paths.get("checkpoints"), list):
        return result.get("ensemble") == [str(c) for c in checkpoints]
    recorded = paths["checkpoints"]
    return len(recorded) == len(checkpoints) and all(same_path(recorded_path(r, out), c)
                                                      for r, c in zip(recorded, checkpoints))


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
