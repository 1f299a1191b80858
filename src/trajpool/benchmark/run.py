"""The benchmark stage: train or reuse each variant's runs, evaluate or reuse them on every dataset,
then tabulate (``render``) and record (``benchmark.json``). ``run_benchmark`` is the entry point.

Every evaluation also scores the set's scenes (``evaluate.scenes``: the model run on the scenes' samples
only) into its result's ``scenes`` and keeps the per-scene numbers beside its sample errors
(``<name>.scenes.npz``), so that it is reused with them and a variant's seeds are combined at two levels."""

from __future__ import annotations

import json
import logging
import os
import platform
import shlex
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy
import torch

from trajpool import __version__
from trajpool.benchmark.layout import (
    ensemble_name,
    recorded_paths,
    result_paths,
    same_checkpoints,
    same_dataset,
)
from trajpool.benchmark.render import Tabulated, tabulate, write_readme
from trajpool.benchmark.spec import BenchmarkSpec, variant_config
from trajpool.data.dataset import Dataset, open_dataset, require_current
from trajpool.errors import TrajpoolError
from trajpool.evaluate.bootstrap import combine_seeds
from trajpool.evaluate.evaluate import evaluate_model, evaluate_scenes
from trajpool.evaluate.samples import SampleErrors
from trajpool.evaluate.scenes import SCENE_STRIDE, NoScenes, SceneErrors, no_scene_summary, scene_summary
from trajpool.features import OPTION_KEYS
from trajpool.formatting import fmt
from trajpool.io import write_json_atomic
from trajpool.models import create_model
from trajpool.progress import Progress
from trajpool.runtime import available_cpus
from trajpool.train import train
from trajpool.train.run import find_checkpoint, load_ensemble, open_run, portable_path, run_dataset, same_path
from trajpool.versions import RUN_VERSIONS, all_versions, describe_stale, stale_keys

log = logging.getLogger(__name__)

# what a reused run must have been trained with (``model_args`` holds maneuver recognition), and the
# feature options among ``features`` (its representation and neighbourhood are the model's)
BUDGET_KEYS = ("data", "model", "model_args", "seed", "stride", "mse_epochs", "nll_epochs", "max_steps",
               "batch_size", "lr", "weight_decay", "maneuver_weight", "maneuvers_in_mse")

Evaluation = tuple[dict[str, Any], SampleErrors]  # a result object and its per-sample errors


# --- training ----------------------------------------------------------------------------------------

def stale_run(run: Path, dataset_versions: dict[str, Any] | None) -> str | None:
    """Why the run in ``run`` was made by other code or data versions than now (None: current)."""
    saved = json.loads((run / "config.json").read_text())
    reasons = []
    if stale_keys(saved.get("versions"), RUN_VERSIONS):
        reasons.append("code " + describe_stale(saved.get("versions"), RUN_VERSIONS))
    if dataset_versions is not None and saved.get("dataset_versions") != dataset_versions:
        reasons.append("dataset versions differ")
    return "; ".join(reasons) or None


def train_or_reuse(spec: BenchmarkSpec, variant: str, seed: int, dataset_versions: dict[str, Any] | None) -> Path:
    """A finished run with the same budget and versions is reused; an interrupted one resumed; a run
    with another budget refused; a stale one refused or retrained (``spec.on_stale``)."""
    cfg = variant_config(spec, variant, seed)
    run = Path(cfg.out)
    if (run / "config.json").exists():
        why = stale_run(run, dataset_versions)
        if why and spec.on_stale == "rebuild":
            log.info("%s: %s was made by other versions (%s); training it again", variant, run, why)
            shutil.rmtree(run)
        elif why:
            raise TrajpoolError(f"{run} was made by other versions ({why}); its numbers cannot enter these tables. "
                                f"Remove it and run again: rm -r {shlex.quote(str(run))}")
    if (run / "config.json").exists():
        record = json.loads((run / "config.json").read_text())
        saved, want = record["train"], asdict(cfg)
        # the dataset by where it is (recorded relative to the run folder, which may have moved with it)
        same_data = same_path(run_dataset(saved.get("data", ""), run, record.get("data_absolute")), cfg.data)
        diff = ([] if same_data else ["data"]) + \
            [k for k in BUDGET_KEYS if k != "data" and saved.get(k) != want.get(k)] + \
            [f"features.{k}" for k in OPTION_KEYS if (saved.get("features") or {}).get(k) != want["features"][k]]
        if diff:
            raise TrajpoolError(f"{run} was trained with a different {', '.join(diff)}; "
                                "use another --out or delete that run")
    summary = run / "summary.json"
    if summary.exists() and json.loads(summary.read_text()).get("stop_reason") in ("epochs", "patience", "max_steps"):
        log.info("%s: reusing the finished run %s", variant, run)
        return run
    if (run / "last.pt").exists():
        log.info("%s: resuming %s", variant, run)
        return train(cfg, resume=run)
    return train(cfg)


def train_variant(spec: BenchmarkSpec, variant: str, dataset_versions: dict[str, Any] | None) -> dict[int, Path]:
    """{seed: run folder} of one variant, trained or reused ({} for an untrained baseline)."""
    if spec.resolved_recipe.is_baseline(variant):
        return {}
    return {seed: train_or_reuse(spec, variant, seed, dataset_versions) for seed in spec.seeds}


# --- evaluation --------------------------------------------------------------------------------------

def _eval_settings(spec: BenchmarkSpec, dataset: Dataset) -> dict[str, Any]:
    """What an evaluation's numbers depend on besides the checkpoint (compared before reusing one): the
    dataset by path and by when it was made (one prepared again in the same folder is another dataset)."""
    return {"data": str(dataset.path), "data_created": dataset.meta.get("created"), "stride": spec.eval_stride,
            "versions": all_versions()}


def _same_bootstrap(res: dict[str, Any], spec: BenchmarkSpec) -> bool:
    boot = res.get("bootstrap") or {}
    return boot.get("resamples") == spec.bootstrap and boot.get("seed") == spec.ci_seed


def scene_errors_path(errors_path: Path) -> Path:
    """Where the per-scene numbers of the evaluation whose sample errors are ``errors_path`` lie."""
    return errors_path.with_name(errors_path.name.removesuffix(".errors.npz") + ".scenes.npz")


def _has_scenes(res: dict[str, Any], errors_path: Path) -> bool:
    """Whether an earlier evaluation scored the scenes at today's stride (and kept their numbers, if any)."""
    scenes = res.get("scenes")
    return isinstance(scenes, dict) and scenes.get("stride") == SCENE_STRIDE and \
        (scenes.get("n_scenes") == 0 or scene_errors_path(errors_path).exists())


def _reusable(result_path: Path, errors_path: Path, ckpt: Path | None, settings: dict[str, Any],
              spec: BenchmarkSpec) -> Evaluation | None:
    """(result, errors) of an earlier evaluation of the same checkpoint under the same settings, else None."""
    if not (result_path.exists() and errors_path.exists()):
        return None
    res = json.loads(result_path.read_text())
    if any(res.get(k) != v for k, v in settings.items() if k != "data") or not _same_bootstrap(res, spec) \
            or not same_dataset(res, spec.out, settings["data"]):  # the dataset by where it is, not as spelled
        return None
    if not _has_scenes(res, errors_path):
        return None
    if ckpt is not None and ckpt.stat().st_mtime > result_path.stat().st_mtime:
        return None
    return res, SampleErrors.load(errors_path)


def evaluate_or_reuse(spec: BenchmarkSpec, dataset: Dataset, variant: str, model_source: Path | list[Path] | None,
                      result_path: Path, errors_path: Path) -> Evaluation:
    """(result, errors) of one trained run (``model_source`` = its folder), of the ensemble of several
    (a list of folders) or of a baseline (None)."""
    sources = model_source if isinstance(model_source, list) else [model_source] if model_source else []
    ckpts = [find_checkpoint(p) for p in sources]
    settings = _eval_settings(spec, dataset)
    members = [str(c) for c in ckpts] if len(ckpts) > 1 else None  # an ensemble's, in its result's "ensemble"
    newest = max(ckpts, key=lambda c: c.stat().st_mtime) if ckpts else None
    previous = _reusable(result_path, errors_path, newest, settings, spec)
    if previous is not None and (same_checkpoints(previous[0], spec.out, ckpts) if members is not None
                                 else previous[0].get("ensemble") is None):
        log.info("%s: reusing the evaluation %s", variant, result_path)  # before loading anything: two reads
        return previous
    features = None
    training: Any = None
    model: Any  # a TrajectoryPredictor, or the Ensemble of several
    if members is not None:
        model, features, runs = load_ensemble(members, name=variant)
        training = {"members": [r.training for r in runs]}
    elif ckpts:
        run = open_run(ckpts[0])
        model, features, training = run.model, run.features, run.training
    else:
        model = create_model(spec.resolved_recipe.config(variant).model)
    t0 = time.perf_counter()
    # evaluation assembles its batches inline (no prefetch thread): every core for the model
    torch.set_num_threads(spec.threads or available_cpus())
    res, errors = evaluate_model(model, dataset, "test", "deo", stride=spec.eval_stride, device=spec.device,
                                 feature_config=features, bootstrap=spec.bootstrap,
                                 ci_seed=spec.ci_seed, return_errors=True)
    eval_s = time.perf_counter() - t0
    try:  # the scenes' samples only: a small share of the evaluation's time
        res["scenes"], scenes = evaluate_scenes(model, dataset, "test", stride=SCENE_STRIDE, device=spec.device,
                                                feature_config=features, bootstrap=spec.bootstrap,
                                                ci_seed=spec.ci_seed)
        scenes.save(scene_errors_path(errors_path))
    except NoScenes as exc:
        log.warning("%s: %s", variant, exc)
        res["scenes"] = no_scene_summary(SCENE_STRIDE, "test", str(exc))
    res.update(variant=variant, checkpoint=", ".join(map(str, ckpts)) if ckpts else None,
               eval_s=eval_s, scene_eval_s=time.perf_counter() - t0 - eval_s, **settings,
               paths=recorded_paths(spec.out, settings["data"], ckpts))
    if members is not None:
        res["ensemble"] = members
    if training is not None:
        res["training"] = training
    errors.save(errors_path)
    write_json_atomic(result_path, res)  # after the errors: a result file implies its errors exist
    return res, errors


def evaluate_variant(spec: BenchmarkSpec, dataset: Dataset, variant: str, runs: dict[int, Path],
                     results_dir: Path) -> tuple[dict[str, Any], list[SampleErrors]]:
    """(result, [errors per seed]) of one variant on ``dataset``, written under ``results_dir``: one
    evaluation for a baseline or a single seed, else one per seed combined by ``combine_seeds``."""
    if not runs or not spec.seed_dirs:
        source = next(iter(runs.values())) if runs else None
        res, err = evaluate_or_reuse(spec, dataset, variant, source, *result_paths(results_dir, variant))
        if runs:
            res["seeds"] = list(runs)
        return res, [err]
    per_seed, errors = [], []
    for seed, run in runs.items():
        res, err = evaluate_or_reuse(spec, dataset, variant, run, *result_paths(results_dir, variant, seed))
        per_seed.append(res)
        errors.append(err)
    combined = combine_seeds(per_seed, errors, list(runs), n_boot=spec.bootstrap, ci_seed=spec.ci_seed)
    if all((r.get("scenes") or {}).get("n_scenes") for r in per_seed):  # the seeds' scenes at two levels
        combined["scenes"] = scene_summary(
            [SceneErrors.load(scene_errors_path(result_paths(results_dir, variant, seed)[1])) for seed in runs],
            spec.bootstrap, spec.ci_seed)
    elif per_seed and "scenes" in per_seed[0]:  # the set has no scene: every seed says so alike
        combined["scenes"] = per_seed[0]["scenes"]
    combined.update(variant=variant, training=[r.get("training") for r in per_seed],
                    **_eval_settings(spec, dataset),
                    paths=recorded_paths(spec.out, str(dataset.path), [find_checkpoint(p) for p in runs.values()]))
    write_json_atomic(results_dir / f"{variant}.json", combined)
    return combined, errors


# --- the stage ---------------------------------------------------------------------------------------

@dataclass
class EvaluatedSet:
    """One dataset the benchmark evaluates on (its own test split, or a cross-scene set): where its
    results go, and the results and per-sample errors so far, by variant."""

    dataset: Dataset
    results_dir: Path
    results: dict[str, dict[str, Any]] = field(default_factory=dict)
    errors: dict[str, list[SampleErrors]] = field(default_factory=dict)


def _open_datasets(spec: BenchmarkSpec) -> tuple[Dataset, dict[str, Dataset]]:
    """The training dataset and {name: dataset} of the cross-scene sets, each checked to be current."""
    dataset = open_dataset(spec.data)
    require_current(dataset)
    test_sets: dict[str, Dataset] = {}
    for path in spec.test_data:
        name = Path(path).resolve().name
        if name in test_sets:
            raise TrajpoolError(f"two --test-data folders are both named {name!r}; their results would share "
                                f"{Path(spec.out) / 'cross' / name}")
        test_sets[name] = open_dataset(path)
        require_current(test_sets[name])
    return dataset, test_sets


def run_variant(spec: BenchmarkSpec, variant: str, sets: list[EvaluatedSet],
                dataset_versions: dict[str, Any] | None) -> dict[int, Path]:
    """Train (or reuse) one variant and evaluate it on every set, then its seeds' ensemble
    (``spec.ensemble``); returns {seed: run folder} ({} for a baseline)."""
    runs = train_variant(spec, variant, dataset_versions)
    for s in sets:
        s.results[variant], s.errors[variant] = evaluate_variant(spec, s.dataset, variant, runs, s.results_dir)
    if spec.ensemble and len(runs) > 1:  # the seeds as one model: after the variant's own evaluations
        ens = ensemble_name(variant, len(runs))
        for s in sets:
            s.results[ens], err = evaluate_or_reuse(spec, s.dataset, ens, list(runs.values()),
                                                    *result_paths(s.results_dir, ens))
            s.errors[ens] = [err]
    return runs


def run_benchmark(spec: BenchmarkSpec) -> dict[str, Any]:
    """Train, evaluate and tabulate every variant of ``spec``; returns the ``benchmark.json`` object."""
    out = Path(spec.out)
    dataset, test_sets = _open_datasets(spec)
    dataset_versions = dataset.meta.get("versions")
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    sets = [EvaluatedSet(dataset, out / "results")] + [
        EvaluatedSet(other, out / "cross" / name / "results") for name, other in test_sets.items()]
    speed: dict[str, dict] = {}
    weight = {v: 1 if spec.resolved_recipe.is_baseline(v) else len(spec.seeds) for v in spec.variants}  # runs
    progress = Progress(sum(weight.values()), "benchmark", "run")
    for variant in spec.variants:
        t0 = time.perf_counter()
        progress.update(0, variant=variant)
        runs = run_variant(spec, variant, sets, dataset_versions)
        if runs:
            summaries = {seed: json.loads((run / "summary.json").read_text()) for seed, run in runs.items()}
            speed[variant] = next(iter(summaries.values())) if len(summaries) == 1 else _mean_speed(summaries)
        log.info("%s: done in %.0f s (RMSE 1–5 s: %s m)", variant, time.perf_counter() - t0,
                 " ".join(fmt(v) for v in sets[0].results[variant]["subsets"]["overall"]["rmse"]))
        progress.update(weight[variant])
    progress.close()

    main = tabulate(sets[0].results, sets[0].errors, out, "In distribution (test split).", spec.bootstrap,
                    spec.ci_seed)
    cross = {name: tabulate(s.results, s.errors, out / "cross" / name, f"Cross-scene ({name}, not trained on).",
                            spec.bootstrap, spec.ci_seed) for name, s in zip(test_sets, sets[1:])}
    history = out / "commands.txt"  # every call that trained or evaluated into DIR, in order
    with history.open("a") as f:
        f.write(f"{started}  {spec.command}\n")
    report = _report(spec, dataset_versions, started, speed, sets, main, cross)
    text = write_readme(out, report, dataset, main, cross, history.read_text().splitlines())
    write_json_atomic(out / "benchmark.json", report)
    report["text"] = text
    return report


def _report(spec: BenchmarkSpec, dataset_versions: dict[str, Any] | None, started: str, speed: dict[str, dict],
            sets: list[EvaluatedSet], main: Tabulated, cross: dict[str, Tabulated]) -> dict[str, Any]:
    """The ``benchmark.json`` object: the spec, versions, machine, speed and every set's results."""
    return {"command": spec.command, "spec": {k: v for k, v in asdict(spec).items() if k != "command"},
            "versions": all_versions(), "dataset_versions": dataset_versions, "machine": machine(),
            "data": str(spec.data), "paths": {"data": portable_path(spec.data, spec.out),  # relative to the folder
                                              "test_data": [portable_path(p, spec.out) for p in spec.test_data]},
            "epochs": spec.epochs, "max_steps": spec.max_steps, "stride": spec.stride,
            "eval_stride": spec.eval_stride, "seed": spec.seeds[0], "seeds": list(spec.seeds),
            "speed": speed, "results": sets[0].results, "ratio_to_cv": main.ratios,
            "ratio_to_baseline": main.baseline,
            "cross": {name: {"data": str(path), "results": s.results, "ratio_to_cv": cross[name].ratios,
                             "ratio_to_baseline": cross[name].baseline}
                      for name, path, s in zip(cross, spec.test_data, sets[1:])},
            "started": started, "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def _mean_speed(per_seed: dict[int, dict]) -> dict[str, Any]:
    """Speed figures averaged over seeds (numbers only), for the details table."""
    out: dict[str, Any] = {}
    for key in ("train_samples_per_s", "epoch_train_s", "epochs", "steps"):
        vals = [v for s in per_seed.values() if isinstance(v := s.get(key), (int, float))]
        if vals:
            out[key] = sum(vals) / len(vals)
    return out


def machine() -> dict[str, Any]:
    return {"trajpool": __version__, "torch": torch.__version__, "numpy": numpy.__version__,
            "python": platform.python_version(), "machine": platform.machine(), "system": platform.platform(),
            "processor": _cpu_name(), "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(),
            "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()
