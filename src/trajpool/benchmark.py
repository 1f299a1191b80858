"""The benchmark stage: train (or reuse) every variant of a recipe (``trajpool.recipes``: the paper's
variants plus vlstm and cv) on one dataset with the same budget, once per training seed; evaluate each
on the test split (every lane-change sample, keep samples thinned by ``eval_stride`` and reweighted);
write the paper's Tables I–III with bootstrap intervals, seed spread and significance-tested winners.

Layout of ``out``::

    runs/<variant>/                  one ``trajpool train`` run folder (a single ``--seed``), or
    runs/<variant>/seed<k>/          one per training seed (``--seeds``)
    results/<variant>.json           the ``trajpool evaluate --json`` object; with several seeds the
                                     mean over seeds, ``rmse_std`` and ``seeds`` (``combine_seeds``)
    results/<variant>.errors.npz     per-sample squared errors (the paired bootstrap of the tables)
    results/per_seed/<variant>/seed<k>.json, .errors.npz   the same per seed (several seeds)
    table1..3.{md,csv,json,tex}, ratio_to_cv.{json,md}, tables.md, README.md, benchmark.json, commands.txt
    cross/<name>/                    the same results/ and tables for each ``test_data`` dataset
                                     (evaluated, never trained on: the cross-scene columns)
    results/<variant>_ens<N>.json, .errors.npz   with ``ensemble`` and N ≥ 2 seeds: the seeds' runs as
                                     one deep ensemble (``models.ensemble``), in ratio_to_cv and the
                                     paired comparisons (not in the paper's Tables I–III)

Reuse: a finished run with the same budget and the same code and dataset versions
(``trajpool.versions``) is reused, an interrupted one resumed; a run with another budget is refused,
and a run made by other versions is refused with the command that removes it (``on_stale="refuse"``,
the CLI) or retrained (``on_stale="rebuild"``, the demo, which owns its folders). An evaluation is
reused only for the same checkpoint, data, test stride, bootstrap settings and versions.
"""

from __future__ import annotations

import json
import logging
import os
import platform
import shlex
import shutil
import time
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Sequence

import numpy as np

from trajpool.errors import TrajpoolError
from trajpool.features import REPRESENTATIONS
from trajpool.progress import Progress
from trajpool.recipes import DEFAULT, Recipe, find_recipe
from trajpool.versions import RUN_VERSIONS, all_versions, describe_stale, stale_keys

if TYPE_CHECKING:
    from trajpool.evaluate.samples import SampleErrors

log = logging.getLogger(__name__)

BUDGET_KEYS = ("data", "model", "maneuvers", "seed", "stride", "mse_epochs", "nll_epochs", "max_steps",
               "batch_size", "lr", "model_args")


@dataclass(frozen=True)
class BenchmarkSpec:
    """Everything that decides a benchmark's numbers (plain data; the CLI and the demo build one)."""

    data: str
    out: str
    recipe: str = DEFAULT  # a recipe's name (configs/<name>/) or a folder or TOML file (``trajpool.recipes``)
    variants: tuple[str, ...] = ()  # variants of the recipe; () = all of them (filled in)
    seeds: tuple[int, ...] = (0,)
    seed_dirs: bool = False  # runs/<variant>/seed<k>/ (``--seeds``) instead of runs/<variant>/ (``--seed``)
    epochs: int | None = None  # per model, split MSE:NLL 5:3 (None: the recipe's 8)
    max_steps: int | None = None
    stride: int = 1  # training sample stride
    eval_stride: int = 1  # keep samples of the test split thinned by this (lane changes: all)
    device: str = "cpu"
    threads: int | None = None
    overrides: tuple[str, ...] = ()  # TrainConfig key=value for every model; SCOPE:key=value for some
    # (``scoped_overrides``)
    test_data: tuple[str, ...] = ()  # other prepared datasets, evaluated but never trained on (cross/<name>/)
    bootstrap: int = 1000  # bootstrap resamples of the intervals and the paired tests
    ci_seed: int = 0
    ensemble: bool = False  # also evaluate each trained variant's seeds as one deep ensemble (<variant>_ens<N>)
    on_stale: Literal["refuse", "rebuild"] = "refuse"
    command: str = field(default="(python API)", compare=False)

    def __post_init__(self) -> None:
        known = self.resolved_recipe.variants()
        if not self.variants:
            object.__setattr__(self, "variants", known)  # frozen: filled in once, as if given
        unknown = [v for v in self.variants if v not in known]
        if unknown:
            raise TrajpoolError(f"unknown variant(s) {', '.join(unknown)} of recipe {self.recipe}; "
                                f"valid: {', '.join(known)}")
        if not self.seeds:
            raise TrajpoolError("give at least one training seed")
        if len(set(self.seeds)) != len(self.seeds):
            raise TrajpoolError(f"training seeds repeat: {list(self.seeds)}")
        if self.eval_stride < 1 or self.stride < 1:
            raise TrajpoolError("strides must be ≥ 1")
        if len(self.seeds) > 1 and not self.seed_dirs:
            raise TrajpoolError("several seeds need one run folder each (seed_dirs=True)")
        if self.ensemble and len(self.seeds) < 2:
            raise TrajpoolError("an ensemble needs at least 2 training seeds (--seeds 0,1,2)")

    @cached_property
    def resolved_recipe(self) -> Recipe:
        """The recipe's files (not a field: ``asdict`` and ``benchmark.json`` hold ``recipe`` as given)."""
        return find_recipe(self.recipe)


# --- training ----------------------------------------------------------------------------------------

def run_dir(spec: BenchmarkSpec, variant: str, seed: int) -> Path:
    base = Path(spec.out) / "runs" / variant
    return base / f"seed{seed}" if spec.seed_dirs else base


def scoped_overrides(overrides: Sequence[str], variant: str, representation: str,
                     variants: Sequence[str]) -> list[str]:
    """The overrides that apply to ``variant``: ``key=value`` applies to every variant,
    ``SCOPE:key=value`` only to those named in the comma-separated SCOPE, by variant name (``csp``) or
    by representation (``cartesian``, ``polar``, ``polar_vr``): e.g. ``cartesian:frame=moving``, an
    input option that only Cartesian models have. ``variants``: the names a scope may give (the recipe's)."""
    out = []
    for item in overrides:
        key = item.split("=", 1)[0]
        if ":" not in key:
            out.append(item)
            continue
        scope, setting = item.split(":", 1)
        names = {s.strip() for s in scope.split(",") if s.strip()}
        unknown = names - set(variants) - set(REPRESENTATIONS)
        if unknown:
            raise TrajpoolError(f"override {item!r}: unknown scope {', '.join(sorted(unknown))}; a scope names "
                                f"variants ({', '.join(variants)}) or representations ({', '.join(REPRESENTATIONS)})")
        if variant in names or representation in names:
            out.append(setting)
    return out


def variant_config(spec: BenchmarkSpec, variant: str, seed: int):
    """The ``TrainConfig`` of one variant and seed: its recipe's files, the spec's budget and overrides."""
    from trajpool.models import create_model
    from trajpool.train.config import split_epochs

    recipe = spec.resolved_recipe
    representation = create_model(recipe.config(variant).model).representation
    over = [f"data={spec.data}", f"out={run_dir(spec, variant, seed)}", f"seed={seed}", f"stride={spec.stride}",
            f"device={spec.device}"] + scoped_overrides(spec.overrides, variant, representation, recipe.variants())
    if spec.max_steps is not None:
        over.append(f"max_steps={spec.max_steps}")
    if spec.threads is not None:
        over.append(f"threads={spec.threads}")
    if spec.epochs is not None:
        mse, nll = split_epochs(spec.epochs)
        over += [f"mse_epochs={mse}", f"nll_epochs={nll}"]
    return recipe.config(variant, over)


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
    from trajpool.train import train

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
        saved = json.loads((run / "config.json").read_text())["train"]
        want = asdict(cfg)
        diff = [k for k in BUDGET_KEYS if saved.get(k) != want.get(k)]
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


# --- evaluation --------------------------------------------------------------------------------------

def _eval_settings(spec: BenchmarkSpec, dataset) -> dict[str, Any]:
    """What an evaluation's numbers depend on besides the checkpoint (compared before reusing one): the
    dataset by path and by when it was made (one prepared again in the same folder is another dataset)."""
    return {"data": str(dataset.path), "data_created": dataset.meta.get("created"), "stride": spec.eval_stride,
            "versions": all_versions()}


def _same_bootstrap(res: dict[str, Any], spec: BenchmarkSpec) -> bool:
    boot = res.get("bootstrap") or {}
    return boot.get("resamples") == spec.bootstrap and boot.get("seed") == spec.ci_seed


def _reusable(result_path: Path, errors_path: Path, ckpt: Path | None, settings: dict[str, Any],
              spec: BenchmarkSpec):
    """(result, errors) of an earlier evaluation of the same checkpoint under the same settings, else None."""
    from trajpool.evaluate.bootstrap import SampleErrors

    if not (result_path.exists() and errors_path.exists()):
        return None
    res = json.loads(result_path.read_text())
    if any(res.get(k) != v for k, v in settings.items()) or not _same_bootstrap(res, spec):
        return None
    if ckpt is not None and ckpt.stat().st_mtime > result_path.stat().st_mtime:
        return None
    return res, SampleErrors.load(errors_path)


def evaluate_or_reuse(spec: BenchmarkSpec, dataset, variant: str, model_source: Path | list[Path] | None,
                      result_path: Path, errors_path: Path):
    """(result, errors) of one trained run (``model_source`` = its folder), of the ensemble of several
    (a list of folders) or of a baseline (None)."""
    import torch

    from trajpool.evaluate.evaluate import evaluate_model
    from trajpool.io import write_json_atomic
    from trajpool.models import create_model
    from trajpool.threads import available_cpus
    from trajpool.train.run import find_checkpoint, open_run

    sources = model_source if isinstance(model_source, list) else [model_source] if model_source else []
    ckpts = [find_checkpoint(p) for p in sources]
    settings = _eval_settings(spec, dataset)
    members = [str(c) for c in ckpts] if len(ckpts) > 1 else None  # an ensemble's, in its result's "ensemble"
    newest = max(ckpts, key=lambda c: c.stat().st_mtime) if ckpts else None
    previous = _reusable(result_path, errors_path, newest, settings, spec)
    if previous is not None and previous[0].get("ensemble") == members:
        log.info("%s: reusing the evaluation %s", variant, result_path)  # before loading anything: two reads
        return previous
    features = None
    training: Any = None
    model: Any  # a TrajectoryPredictor, or the Ensemble of several
    if members is not None:
        from trajpool.models.ensemble import load_ensemble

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
    res.update(variant=variant, checkpoint=", ".join(map(str, ckpts)) if ckpts else None,
               eval_s=time.perf_counter() - t0, **settings)
    if members is not None:
        res["ensemble"] = members
    if training is not None:
        res["training"] = training
    errors.save(errors_path)
    write_json_atomic(result_path, res)  # after the errors: a result file implies its errors exist
    return res, errors


def ensemble_name(variant: str, members: int) -> str:
    """The result name of the ensemble of ``members`` seeds of ``variant``: ``polar_vr_ens3``."""
    return f"{variant}_ens{members}"


def train_variant(spec: BenchmarkSpec, variant: str, dataset_versions: dict[str, Any] | None) -> dict[int, Path]:
    """{seed: run folder} of one variant, trained or reused ({} for an untrained baseline)."""
    if spec.resolved_recipe.is_baseline(variant):
        return {}
    return {seed: train_or_reuse(spec, variant, seed, dataset_versions) for seed in spec.seeds}


# --- the folder layout (written here; read by the report and scripts/compare_benchmarks.py) ------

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
    from trajpool.evaluate.samples import SampleErrors

    per_seed = sorted((results_dir / "per_seed" / variant).glob("seed*.errors.npz"),
                      key=lambda p: int(p.name[len("seed"):].split(".")[0]))
    if per_seed:
        return [SampleErrors.load(p) for p in per_seed]
    single = result_paths(results_dir, variant)[1]
    if single.is_file():
        return [SampleErrors.load(single)]
    raise TrajpoolError(f"{results_dir}: no errors of {variant!r} (per_seed/{variant}/seed*.errors.npz or "
                        f"{variant}.errors.npz); was it in the benchmark's --models?")


def evaluate_variant(spec: BenchmarkSpec, dataset, variant: str, runs: dict[int, Path], results_dir: Path):
    """(result, [errors per seed]) of one variant on ``dataset``, written under ``results_dir``: one
    evaluation for a baseline or a single seed, else one per seed combined by ``combine_seeds``."""
    from trajpool.evaluate.bootstrap import combine_seeds
    from trajpool.io import write_json_atomic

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
    combined.update(variant=variant, training=[r.get("training") for r in per_seed],
                    **_eval_settings(spec, dataset))
    write_json_atomic(results_dir / f"{variant}.json", combined)
    return combined, errors


def ratio_to_cv(results: dict[str, dict]) -> dict[str, dict[str, list[float | None]]]:
    """{variant: {subset: RMSE / CV's RMSE at 1–5 s}} (None where either is missing; {} without cv)."""
    cv = results.get("cv")
    if cv is None:
        return {}
    out: dict[str, dict[str, list[float | None]]] = {}
    for variant, res in results.items():
        out[variant] = {}
        for subset, sub in res["subsets"].items():
            base = (cv["subsets"].get(subset) or {}).get("rmse") or [None] * 5
            out[variant][subset] = [None if a is None or b in (None, 0) else a / b for a, b in zip(sub["rmse"], base)]
    return out


def ratio_markdown(ratios: dict[str, dict[str, list[float | None]]], title: str) -> str:
    """RMSE / CV at 3 s and 5 s per variant and subset: < 1 beats constant velocity."""
    if not ratios:
        return ""
    subsets = list(next(iter(ratios.values())))
    lines = [f"**{title}** RMSE relative to constant velocity at 3 s / 5 s (below 1: better than CV).", "",
             "| variant | " + " | ".join(subsets) + " |", "|---|" + "---:|" * len(subsets)]
    for variant, per in ratios.items():
        cells = [f"{_fmt(per[s][2])} / {_fmt(per[s][4])}" for s in subsets]
        lines.append(f"| {variant} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def pairwise(results: dict[str, dict], errors: dict[str, list], n_boot: int, seed: int,
             horizons: tuple[int, ...] = (3, 5)) -> list[dict[str, Any]]:
    """Every pair of the paper's five methods (and vlstm / cv / cv_raw when run), and each of their
    ensembles (``<variant>_ens<N>``) against its variant and cv, per subset and horizon: RMSE(a) − RMSE(b)
    with its 95 % paired vehicle-bootstrap interval on the same test samples."""
    from itertools import combinations

    from trajpool.evaluate.bootstrap import paired_difference_ci
    from trajpool.evaluate.tables import BASELINES, FIVE

    names = [v for v in (*FIVE, *BASELINES) if v in errors]
    pairs = list(combinations(names, 2))
    for variant in names:
        ens = next((e for e in errors if e.startswith(f"{variant}_ens") and e[len(variant) + 4:].isdigit()), None)
        if ens is not None:
            pairs += [(ens, variant)] + ([(ens, "cv")] if "cv" in errors else [])
    rows = []
    for subset in results[names[0]]["subsets"] if names else ():
        for a, b in pairs:
            ci = paired_difference_ci(errors[a], errors[b], subset, n_boot=n_boot, seed=seed)
            for h in horizons:
                ra, rb = results[a]["subsets"][subset]["rmse"][h - 1], results[b]["subsets"][subset]["rmse"][h - 1]
                lo, hi = (float(v) for v in ci[h - 1])
                if ra is None or rb is None or not (np.isfinite(lo) and np.isfinite(hi)):
                    continue
                rows.append({"subset": subset, "horizon_s": h, "a": a, "b": b, "difference_m": ra - rb,
                             "ci": [lo, hi], "verdict": "a better" if hi < 0 else "b better" if lo > 0 else "tie"})
    return rows


def pairwise_markdown(rows: list[dict[str, Any]], horizon: int = 5) -> str:
    """The significant pairs per subset at ``horizon`` s, then how many pairs were ties."""
    from trajpool.evaluate.tables import DISPLAY

    lines = [f"**Paired comparisons at {horizon} s** (RMSE difference, 95 % paired vehicle-bootstrap interval; "
             "only pairs whose interval excludes zero are listed).", ""]
    for subset in dict.fromkeys(r["subset"] for r in rows):
        sel = [r for r in rows if r["subset"] == subset and r["horizon_s"] == horizon]
        sig = [r for r in sel if r["verdict"] != "tie"]
        parts = []
        for r in sorted(sig, key=lambda r: -abs(r["difference_m"])):
            win, lose = (r["a"], r["b"]) if r["verdict"] == "a better" else (r["b"], r["a"])
            d = abs(r["difference_m"])
            lo, hi = sorted(abs(v) for v in r["ci"])
            parts.append(f"{DISPLAY.get(win, win)} < {DISPLAY.get(lose, lose)} by {d:.2f} [{lo:.2f}, {hi:.2f}]")
        lines.append(f"- *{subset}*: " + ("; ".join(parts) if parts else "no significant difference")
                     + f" ({len(sel) - len(sig)} of {len(sel)} pairs tie).")
    return "\n".join(lines) + "\n"


@dataclass
class Tabulated:
    """What ``tabulate`` wrote for one evaluated dataset, for the benchmark's README."""

    tables: list
    ratios: dict[str, dict[str, list[float | None]]]
    ratio_md: str  # "" without cv
    pairs_md: str  # "" without bootstrap


def tabulate(results: dict[str, dict], errors: dict[str, list], out: Path, title: str, bootstrap: int = 1000,
             ci_seed: int = 0) -> Tabulated:
    """Tables I–III, the ratio to CV and the paired comparisons of one evaluated dataset, into ``out``."""
    from trajpool.evaluate.tables import paper_tables, write_tables
    from trajpool.io import write_json_atomic, write_text_atomic

    tables = paper_tables(results, errors)
    write_tables(tables, out)
    ratios = ratio_to_cv(results)
    ratio_md = ratio_markdown(ratios, title)
    if ratios:
        write_json_atomic(out / "ratio_to_cv.json", ratios)
        write_text_atomic(out / "ratio_to_cv.md", ratio_md)
    pairs_md = ""
    if bootstrap > 0:
        pairs = pairwise(results, errors, bootstrap, ci_seed)
        pairs_md = pairwise_markdown(pairs, 3) + "\n" + pairwise_markdown(pairs, 5)
        write_json_atomic(out / "pairs.json", pairs)
        write_text_atomic(out / "pairs.md", pairs_md)
    return Tabulated(tables, ratios, ratio_md, pairs_md)


# --- the stage ---------------------------------------------------------------------------------------

def machine() -> dict[str, Any]:
    import numpy
    import torch

    from trajpool import __version__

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


def run_benchmark(spec: BenchmarkSpec) -> dict[str, Any]:
    """Train, evaluate and tabulate every variant of ``spec``; returns the ``benchmark.json`` object."""
    from trajpool.data.store import open_dataset, require_current
    from trajpool.evaluate.tables import to_markdown
    from trajpool.io import write_json_atomic, write_text_atomic

    out = Path(spec.out)
    dataset = open_dataset(spec.data)
    require_current(dataset)
    test_sets = {}
    for path in spec.test_data:
        name = Path(path).resolve().name
        if name in test_sets:
            raise TrajpoolError(f"two --test-data folders are both named {name!r}; their results would share "
                                f"{out / 'cross' / name}")
        test_sets[name] = open_dataset(path)
        require_current(test_sets[name])
    dataset_versions = dataset.meta.get("versions")
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    results: dict[str, dict] = {}
    errors: dict[str, list] = {}
    cross: dict[str, dict[str, dict]] = {name: {} for name in test_sets}
    cross_errors: dict[str, dict[str, list]] = {name: {} for name in test_sets}
    speed: dict[str, dict] = {}
    weight = {v: 1 if spec.resolved_recipe.is_baseline(v) else len(spec.seeds) for v in spec.variants}  # runs
    progress = Progress(sum(weight.values()), "benchmark", "run")
    for variant in spec.variants:
        t0 = time.perf_counter()
        progress.update(0, variant=variant)
        runs = train_variant(spec, variant, dataset_versions)
        results[variant], errors[variant] = evaluate_variant(spec, dataset, variant, runs, out / "results")
        for name, other in test_sets.items():
            cross[name][variant], cross_errors[name][variant] = evaluate_variant(
                spec, other, variant, runs, out / "cross" / name / "results")
        if spec.ensemble and len(runs) > 1:  # the seeds as one model: after the variant's own evaluations
            ens = ensemble_name(variant, len(runs))
            sets = [(dataset, out / "results", results, errors)] + [
                (other, out / "cross" / name / "results", cross[name], cross_errors[name])
                for name, other in test_sets.items()]
            for data, where, res_d, err_d in sets:
                res_d[ens], err = evaluate_or_reuse(spec, data, ens, list(runs.values()), *result_paths(where, ens))
                err_d[ens] = [err]
        if runs:
            summaries = {seed: json.loads((run / "summary.json").read_text()) for seed, run in runs.items()}
            speed[variant] = next(iter(summaries.values())) if len(summaries) == 1 else _mean_speed(summaries)
        log.info("%s: done in %.0f s (RMSE 1–5 s: %s m)", variant, time.perf_counter() - t0,
                 " ".join(_fmt(v) for v in results[variant]["subsets"]["overall"]["rmse"]))
        progress.update(weight[variant])
    progress.close()

    main = tabulate(results, errors, out, "In distribution (test split).", spec.bootstrap, spec.ci_seed)
    cross_tables = {name: tabulate(cross[name], cross_errors[name], out / "cross" / name,
                                   f"Cross-scene ({name}, not trained on).", spec.bootstrap, spec.ci_seed)
                    for name in test_sets}
    history = out / "commands.txt"  # every call that trained or evaluated into DIR, in order
    with history.open("a") as f:
        f.write(f"{started}  {spec.command}\n")
    report = {"command": spec.command, "spec": {k: v for k, v in asdict(spec).items() if k != "command"},
              "versions": all_versions(), "dataset_versions": dataset_versions, "machine": machine(),
              "data": str(spec.data), "epochs": spec.epochs, "max_steps": spec.max_steps, "stride": spec.stride,
              "eval_stride": spec.eval_stride, "seed": spec.seeds[0], "seeds": list(spec.seeds),
              "speed": speed, "results": results, "ratio_to_cv": main.ratios,
              "cross": {name: {"data": str(path), "results": cross[name], "ratio_to_cv": cross_tables[name].ratios}
                        for name, path in zip(test_sets, spec.test_data)},
              "started": started, "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    text = readme_markdown(report, dataset, main, history.read_text().splitlines())
    for name, tab in cross_tables.items():
        text += f"\n## Cross-scene: {name} (not trained on; `cross/{name}/`)\n\n" + tab.ratio_md + "\n" + \
            "\n".join(to_markdown(t) for t in tab.tables)
    write_text_atomic(out / "tables.md", text)
    write_text_atomic(out / "README.md", text)
    write_json_atomic(out / "benchmark.json", report)
    report["text"] = text
    return report


def _mean_speed(per_seed: dict[int, dict]) -> dict[str, Any]:
    """Speed figures averaged over seeds (numbers only), for the details table."""
    out: dict[str, Any] = {}
    for key in ("train_samples_per_s", "epoch_train_s", "epochs", "steps"):
        vals = [v for s in per_seed.values() if isinstance(v := s.get(key), (int, float))]
        if vals:
            out[key] = sum(vals) / len(vals)
    return out


def _fmt(v: float | None, digits: int = 2) -> str:
    return "—" if v is None else f"{v:.{digits}f}"


def details_markdown(results: dict[str, dict], speed: dict[str, dict]) -> str:
    """Per-variant full metrics (overall) and training speed."""
    lines = ["| variant | seeds | n test | RMSE 1–5 s (m) | NLL 1–5 s (nats) | ADE | FDE | minADE | minFDE | "
             "lat acc | lon acc | train samples/s | epoch wall (s) | epochs | steps |",
             "|---|---|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for v, r in results.items():
        o = r["subsets"]["overall"]
        acc = r.get("maneuver_accuracy") or {}
        s = speed.get(v, {})
        seeds = ",".join(str(x) for x in r.get("seeds", [])) or "—"
        lines.append(f"| {v} | {seeds} | {o['n']} | {' '.join(_fmt(x) for x in o['rmse'])} | "
                     f"{' '.join(_fmt(x) for x in o['nll'])} | {_fmt(o['ade'])} | {_fmt(o['fde'])} | "
                     f"{_fmt(o['min_ade'])} | {_fmt(o['min_fde'])} | {_fmt(acc.get('lat'))} | {_fmt(acc.get('lon'))} | "
                     f"{_fmt(s.get('train_samples_per_s'), 0)} | {_fmt(s.get('epoch_train_s'), 1)} | "
                     f"{_fmt(s.get('epochs'), 0) if s.get('epochs') is not None else '—'} | "
                     f"{_fmt(s.get('steps'), 0) if s.get('steps') is not None else '—'} |")
    return "\n".join(lines) + "\n"


def _training_records(result: dict[str, Any]) -> list[dict[str, Any]]:
    """The training record(s) of a result: one per seed (a combined result holds a list)."""
    training = result.get("training")
    records = training if isinstance(training, list) else [training]
    return [t for t in records if isinstance(t, dict)]


def readme_markdown(report: dict[str, Any], dataset, main: Tabulated, history: Sequence[str]) -> str:
    """The benchmark folder's README: how the numbers were made, the tables, the full metrics."""
    from trajpool.evaluate.tables import to_markdown

    spec = report["spec"]
    counts = dataset.meta.get("counts", {})
    events = counts.get("events", {}).get("test") if isinstance(counts.get("events"), dict) else None
    warnings = [f"- **{v}** (seed {t.get('seed')}): its NLL phase never ran (stopped by {t.get('stop_reason')}); "
                "its maneuver heads and variances are untrained."
                for v, r in report["results"].items() for t in _training_records(r) if t.get("nll_phase_ran") is False]
    header = ["# trajpool benchmark", "",
              f"Command: `{report['command']}`  ",
              f"Started {report['started']}, finished {report['finished']}.", "",
              f"Data: `{report['data']}` ({dataset.num_samples} samples; test split "
              f"{counts.get('samples', {}).get('test', '—')} samples"
              + (f"; distinct test vehicles with a left / right / merge change: {events.get('left')} / "
                 f"{events.get('right')} / {events.get('merge')}" if events else "") + ").  ",
              f"Budget per model: epochs {spec['epochs'] or 8} (MSE:NLL 5:3, at least one NLL epoch), max steps "
              f"{spec['max_steps'] or '—'}, training stride {spec['stride']}, training seeds "
              f"{', '.join(map(str, spec['seeds']))}, torch threads {spec['threads'] or 'default'}, recipe "
              f"{spec['recipe']}, overrides "
              f"{' '.join(spec['overrides']) or '—'}.  ",
              f"Test split: every merge / left / right sample; keep samples every {spec['eval_stride']}-th frame, "
              "reweighted in *overall*. Intervals: 95 % bootstrap over vehicles "
              f"({spec['bootstrap']} resamples, seed {spec['ci_seed']}); with several seeds the value is the mean "
              "over seeds. Bold: better than every other column of its group by a paired bootstrap "
              "(the 95 % interval of the difference excludes zero); ties stay plain.", "",
              *(["Warnings:", "", *warnings, ""] if warnings else []),
              "Commands run into this folder (runs and evaluations are reused across them):", "",
              *[f"    {line}" for line in history], "",
              "RMSE in metres at exactly 1–5 s (Deo convention), Cartesian, point = mean of the most probable "
              "maneuver mode; Tables II–III use the variants with maneuver recognition. — = no samples / not run.", "",
              "Versions: " + ", ".join(f"{k} {v}" for k, v in report["machine"].items())
              + "; code " + json.dumps(report["versions"]), ""]
    body = [to_markdown(t) for t in main.tables]
    ratio = main.ratio_md + ("\n" + main.pairs_md if main.pairs_md else "")
    return "\n".join(header) + "\n" + "\n".join(body) + ("\n" + ratio if ratio else "") + \
        "\n## All variants (overall test set)\n\n" + details_markdown(report["results"], report["speed"])
