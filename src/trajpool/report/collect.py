"""Where the report's inputs are: the results under a run or benchmark folder, by variant.

What is looked for (recursively, a few levels deep; never in the report's own folder):
- evaluation JSON objects (``{"model", "horizon", "subsets": {...}, ...}``), one per variant (a
  benchmark's ``results/<variant>.json``, its seeds combined) or per run;
- ``metrics.jsonl`` training records, one file per run (a benchmark's ``runs/<variant>/seed<k>/``
  are the seeds of one variant);
- a benchmark's ``benchmark.json`` (the title, how the results were made), ``ratio_to_baseline.json``
  and ``pairs.json`` (the summary's ratios, intervals and verdicts);
- checkpoints (``best.pt``, else ``last.pt``) for the scene pictures, which also need the dataset
  (``data=`` or the path recorded in the run's ``config.json``); with the dataset, a folder of runs
  without physics baselines is evaluated here (``report.live``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trajpool.benchmark.stats import ratio_to_baseline
from trajpool.data.dataset import open_dataset
from trajpool.errors import InputError, TrajpoolError
from trajpool.io import read_jsonl
from trajpool.report.live import DEFAULT_STRIDE, Evaluated, evaluate_here
from trajpool.report.naming import is_physics, ordered
from trajpool.train.run import recorded_path

MAX_DEPTH = 4


@dataclass
class RunResult:
    """What one run folder (or one loose evaluation file) contributed."""

    label: str
    folder: Path
    evaluation: dict[str, Any] | None = None
    metrics: list[dict[str, Any]] = field(default_factory=list)
    checkpoint: Path | None = None
    config: dict[str, Any] | None = None


# a benchmark's per-seed evaluations (combined in results/<variant>.json) and its cross-scene folders
# (other datasets: never mixed into the in-distribution figures)
SKIPPED_FOLDERS = ("per_seed", "cross")


def _walk(root: Path, depth: int = 0, skip: Path | None = None):
    yield root
    if depth >= MAX_DEPTH:
        return
    for child in sorted(root.iterdir()):
        if child.is_dir() and not child.name.startswith(".") and child.name not in SKIPPED_FOLDERS \
                and (skip is None or child.resolve() != skip):
            yield from _walk(child, depth + 1, skip)


def is_evaluation(obj: Any) -> bool:
    return isinstance(obj, dict) and isinstance(obj.get("subsets"), dict) and "overall" in obj["subsets"]


def load_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, OSError):
        return None


def _read_folder(folder: Path, root: Path, run: RunResult, loose: list[RunResult]) -> list[Path]:
    """Fill ``run`` from one folder (metrics, checkpoint, config, its evaluation); evaluations that are
    not the run's go to ``loose``; returns the folder's Markdown tables."""
    metrics = folder / "metrics.jsonl"
    if metrics.exists():
        run.metrics = read_jsonl(metrics)
    run.checkpoint = next((folder / n for n in ("best.pt", "last.pt") if (folder / n).exists()), None)
    cfg = load_json(folder / "config.json") if (folder / "config.json").exists() else None
    run.config = cfg if isinstance(cfg, dict) else None
    evals = []
    for path in sorted(folder.glob("*.json")):
        obj = load_json(path)
        if is_evaluation(obj):
            evals.append((path, obj))
        elif isinstance(obj, dict) and isinstance(obj.get("models"), dict):
            # a combined file {"models": {name: evaluation}} (benchmark results)
            evals += [(path.with_name(f"{name}.json"), ev) for name, ev in obj["models"].items() if is_evaluation(ev)]
    is_run = run.checkpoint is not None or bool(run.metrics)
    for path, obj in evals:
        if run.evaluation is None and len(evals) == 1 and (folder != root or is_run):
            run.evaluation = obj
        else:
            loose.append(RunResult(label=path.stem if folder == root else f"{run.label}/{path.stem}",
                                   folder=folder, evaluation=obj))
    mds = [p for p in sorted(folder.glob("*.md")) if folder == root or p.name.startswith("table")]
    if any(p.name != "tables.md" and p.name.startswith("table") for p in mds):
        mds = [p for p in mds if p.name != "tables.md"]  # the benchmark's all-in-one copy
    return [p for p in mds if p.name.lower() != "readme.md"]


def discover(root: str | Path, skip: str | Path | None = None) -> tuple[list[RunResult], list[Path]]:
    """Runs (with their evaluation, metrics and checkpoint) and Markdown table files under ``root``
    (not under ``skip``: the report's own folder)."""
    root = Path(root)
    if not root.exists():
        raise InputError(root, "no such run or benchmark folder")
    if not root.is_dir():
        raise InputError(root, "expected a run or benchmark folder")
    runs: dict[Path, RunResult] = {}
    loose: list[RunResult] = []
    tables: list[Path] = []
    for folder in _walk(root, skip=None if skip is None else Path(skip).resolve()):
        label = folder.relative_to(root).as_posix() if folder != root else folder.name
        run = RunResult(label=label, folder=folder)
        tables += _read_folder(folder, root, run, loose)
        if run.evaluation is not None or run.metrics or run.checkpoint is not None:
            runs[folder] = run
    # the benchmark layout: results/<variant>.json belongs to runs/<variant>/
    by_name: dict[str, list[RunResult]] = {}
    for r in runs.values():
        by_name.setdefault(r.folder.name, []).append(r)
    unmatched = []
    for r in loose:
        owners = [o for o in by_name.get(r.label.rsplit("/", 1)[-1], []) if o.evaluation is None]
        if len(owners) == 1:
            owners[0].evaluation = r.evaluation
        else:
            unmatched.append(r)
    results = list(runs.values()) + unmatched
    short = [r.label.rsplit("/", 1)[-1] for r in results]  # the last path component where unambiguous
    for r, name in zip(results, short):
        if short.count(name) == 1:
            r.label = name
    for r in results:  # a single run folder: labelled by its model name rather than the folder's
        if r.folder == root and r.evaluation is not None and r.label == root.name:
            r.label = str(r.evaluation.get("model") or r.label)
    seen: set[str] = set()
    unique = []  # the same evaluation found twice (a run's own file and a combined file): keep the run's
    for r in results:
        key = json.dumps(r.evaluation, sort_keys=True) if r.evaluation is not None else f"run:{r.folder}"
        if key in seen and r.evaluation is not None and not r.metrics:
            continue
        seen.add(key)
        unique.append(r)
    return unique, tables


def variant_of(run: RunResult, root: Path) -> str:
    """The variant a run belongs to: ``<variant>`` of a benchmark's ``runs/<variant>[/seed<k>]/``
    (``trajpool.benchmark``'s layout), else the run's label."""
    parts = run.folder.relative_to(root).parts if run.folder.is_relative_to(root) else ()
    return parts[1] if len(parts) >= 2 and parts[0] == "runs" else run.label


@dataclass
class Collected:
    """Everything the report shows, by variant."""

    root: Path
    evals: dict[str, dict[str, Any]] = field(default_factory=dict)
    curves: dict[str, list[list[dict[str, Any]]]] = field(default_factory=dict)  # a record list per seed
    checkpoints: dict[str, list[Path]] = field(default_factory=dict)
    configs: dict[str, dict[str, Any]] = field(default_factory=dict)
    benchmark: dict[str, Any] | None = None
    ratio: dict[str, Any] = field(default_factory=dict)  # ``stats.ratio_to_baseline``'s object
    pairs: list[dict[str, Any]] | None = None
    tables: list[Path] = field(default_factory=list)
    data: Path | None = None
    live: Evaluated | None = None
    live_note: str = ""

    @property
    def strongest(self) -> dict[str, list[str | None]]:
        return self.ratio.get("baseline") or {}


def collect(root: Path, out: Path, data: str | Path | None, evaluate: bool, eval_stride: int | None) -> Collected:
    """The variants under ``root`` with their evaluation, training records, checkpoints and config;
    a folder of runs without baselines evaluated here where a dataset is at hand."""
    results, tables = discover(root, skip=out)
    found = Collected(root=root, tables=tables)
    homes: list[tuple[dict[str, Any], Path]] = []  # each run's config and the folder it records paths from
    for r in results:
        name = variant_of(r, root)
        if r.evaluation is not None:
            found.evals.setdefault(name, r.evaluation)
        if r.metrics:
            found.curves.setdefault(name, []).append(r.metrics)
        if r.checkpoint is not None:
            found.checkpoints.setdefault(name, []).append(r.checkpoint)
        if r.config is not None:
            found.configs.setdefault(name, r.config)
            homes.append((r.config, r.folder))
    bench = load_json(root / "benchmark.json")
    found.benchmark = bench if isinstance(bench, dict) else None
    found.data = Path(data) if data is not None else dataset_from_config(found.benchmark, root) or next(
        (d for config, folder in homes if (d := dataset_from_config(config, folder))), None)
    if evaluate and found.benchmark is None and found.checkpoints and not any(map(is_physics, found.evals)):
        _evaluate_here(found, out, eval_stride)
    ratio = load_json(root / "ratio_to_baseline.json")
    found.ratio = ratio if isinstance(ratio, dict) and isinstance(ratio.get("baseline"), dict) else \
        found.ratio or (ratio_to_baseline(found.evals) if any(map(is_physics, found.evals)) else {})
    pairs = load_json(root / "pairs.json")
    found.pairs = pairs if isinstance(pairs, list) else found.pairs
    found.evals = {n: found.evals[n] for n in ordered(found.evals)}
    return found


def _evaluate_here(found: Collected, out: Path, eval_stride: int | None) -> None:
    """Evaluate the runs and the physics baselines (``report.live``) and take their results."""
    if found.data is None:
        found.live_note = ("Not evaluated here: no dataset was given or recorded in the run's config (pass "
                           "--data DATASET to see its RMSE per class against the physics baselines).")
        return
    strides = {int(ev["stride"]) for ev in found.evals.values() if isinstance(ev.get("stride"), int)}
    stride = eval_stride or (strides.pop() if len(strides) == 1 else DEFAULT_STRIDE)
    ckpts = [paths[0] for paths in found.checkpoints.values()]
    live = evaluate_here(ckpts, found.data, out, stride=stride)
    renamed = {old: live.variants[paths[0]] for old, paths in found.checkpoints.items()}
    found.curves = {renamed.get(k, k): v for k, v in found.curves.items()}
    found.checkpoints = {renamed.get(k, k): v for k, v in found.checkpoints.items()}
    found.configs = {renamed.get(k, k): v for k, v in found.configs.items()}
    found.evals = dict(live.results)
    found.ratio, found.pairs, found.live = live.ratio, live.pairs, live
    found.live_note = (f"Evaluated when this report was made: the test split of {found.data}, every merge, left "
                       f"and right sample and every {stride}th keep sample (reweighted in overall), with the four "
                       "physics baselines; the results are in evaluations/ beside this page.")


def dataset_from_config(config: dict[str, Any] | None, base: Path) -> Path | None:
    """The dataset folder that a run's config or a ``benchmark.json`` in folder ``base`` records: its
    ``paths.data``, or a ``data``/``dataset``/``data_dir`` key (nested ok), each relative to ``base``
    (``train.run.recorded_path``, with ``data_absolute`` where the folder moved without its dataset) or,
    as older folders wrote it, as given."""
    if not isinstance(config, dict):
        return None
    paths = config.get("paths")
    if isinstance(paths, dict) and isinstance(paths.get("data"), str):
        cand = recorded_path(paths["data"], base, paths.get("data_absolute"))
        if cand.is_dir():
            return cand
    absolute = config.get("data_absolute") if isinstance(config.get("data_absolute"), str) else None
    stack: list[Any] = [config]
    while stack:
        node = stack.pop()
        if not isinstance(node, dict):
            continue
        for key in ("data", "dataset", "data_dir", "data_path"):
            value = node.get(key)
            if isinstance(value, str) and value:
                for cand in (recorded_path(value, base, absolute), Path(value)):
                    if cand.is_dir():
                        return cand
        stack.extend(v for k, v in node.items() if isinstance(v, dict) and k not in ("results", "cross"))
    return None


def recordings(data: Path | None) -> int | None:
    """How many recordings the dataset holds (None where it cannot be opened)."""
    if data is None:
        return None
    try:
        return len(open_dataset(data).recordings)
    except TrajpoolError:
        return None
