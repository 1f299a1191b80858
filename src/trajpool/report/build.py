"""``write_report``: find the results under a run or benchmark folder and write the HTML report + PNGs.

What is looked for (recursively, a few levels deep):
- evaluation JSON objects (``{"model", "horizon", "subsets": {...}, ...}``), one per model run;
- ``metrics.jsonl`` training records, one file per run;
- the benchmark's Markdown tables (``*.md`` with pipe tables);
- checkpoints (``best.pt``, else ``last.pt``) for the scene pictures, which also need the dataset
  (``data=`` or the path recorded in the run's ``config.json``).
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trajpool.benchmark.layout import results_folders
from trajpool.errors import InputError, TrajpoolError
from trajpool.formatting import DASH, fmt
from trajpool.io import atomic_path, read_jsonl, write_text_atomic
from trajpool.progress import Progress
from trajpool.report import figures as F
from trajpool.report.html import Page, markdown_tables
from trajpool.report.samples import scene_samples
from trajpool.report.scene import scene_figure

log = logging.getLogger(__name__)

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


def _walk(root: Path, depth: int = 0):
    yield root
    if depth >= MAX_DEPTH:
        return
    for child in sorted(root.iterdir()):
        if child.is_dir() and not child.name.startswith(".") and child.name not in SKIPPED_FOLDERS:
            yield from _walk(child, depth + 1)


def is_evaluation(obj: Any) -> bool:
    return isinstance(obj, dict) and isinstance(obj.get("subsets"), dict) and "overall" in obj["subsets"]


def _load_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None


def discover(root: str | Path) -> tuple[list[RunResult], list[Path]]:
    """Runs (with their evaluation, metrics and checkpoint) and Markdown table files under ``root``."""
    root = Path(root)
    if not root.exists():
        raise InputError(root, "no such run or benchmark folder")
    if not root.is_dir():
        raise InputError(root, "expected a run or benchmark folder")
    runs: dict[Path, RunResult] = {}
    loose: list[RunResult] = []
    tables: list[Path] = []
    for folder in _walk(root):
        label = folder.relative_to(root).as_posix() if folder != root else folder.name
        run = runs.get(folder) or RunResult(label=label, folder=folder)
        metrics = folder / "metrics.jsonl"
        if metrics.exists():
            run.metrics = read_jsonl(metrics)
        for name in ("best.pt", "last.pt"):
            if (folder / name).exists():
                run.checkpoint = folder / name
                break
        cfg = folder / "config.json"
        if cfg.exists():
            obj = _load_json(cfg)
            run.config = obj if isinstance(obj, dict) else None
        evals = []
        for path in sorted(folder.glob("*.json")):
            obj = _load_json(path)
            if is_evaluation(obj):
                evals.append((path, obj))
            elif isinstance(obj, dict) and isinstance(obj.get("models"), dict):
                # a combined file {"models": {name: evaluation}} (benchmark results)
                for name, ev in obj["models"].items():
                    if is_evaluation(ev):
                        evals.append((path.with_name(f"{name}.json"), ev))
        is_run = run.checkpoint is not None or bool(run.metrics)
        for path, obj in evals:
            if run.evaluation is None and len(evals) == 1 and (folder != root or is_run):
                run.evaluation = obj
            else:
                loose.append(RunResult(label=path.stem if folder == root else f"{label}/{path.stem}",
                                       folder=folder, evaluation=obj))
        mds = [p for p in sorted(folder.glob("*.md")) if folder == root or p.name.startswith("table")]
        if any(p.name != "tables.md" and p.name.startswith("table") for p in mds):
            mds = [p for p in mds if p.name != "tables.md"]  # the benchmark's all-in-one copy
        tables.extend(p for p in mds if p.name.lower() != "readme.md")
        if run.evaluation is not None or run.metrics or run.checkpoint is not None:
            runs[folder] = run
    # the benchmark layout: results/<variant>.json belongs to runs/<variant>/
    by_name: dict[str, list[RunResult]] = {}
    for r in runs.values():
        by_name.setdefault(r.folder.name, []).append(r)
    unmatched = []
    for r in loose:
        stem = r.label.rsplit("/", 1)[-1]
        owners = [o for o in by_name.get(stem, []) if o.evaluation is None]
        if len(owners) == 1:
            owners[0].evaluation = r.evaluation
        else:
            unmatched.append(r)
    results = list(runs.values()) + unmatched
    # short labels: the last path component where that is unambiguous
    short = [r.label.rsplit("/", 1)[-1] for r in results]
    for r, name in zip(results, short):
        if short.count(name) == 1:
            r.label = name
    # single run folder: label it by its model name rather than "."
    for r in results:
        if r.folder == root and r.evaluation is not None and r.label == root.name:
            r.label = str(r.evaluation.get("model") or r.label)
    # the same evaluation found twice (a run's own file and a combined file): keep the run's
    seen: set[str] = set()
    unique = []
    for r in results:
        key = json.dumps(r.evaluation, sort_keys=True) if r.evaluation is not None else f"run:{r.folder}"
        if key in seen and r.evaluation is not None and not r.metrics:
            continue
        seen.add(key)
        unique.append(r)
    return unique, tables


MANEUVER_METRICS_HEADER = ["head", "class", "precision", "recall", "AUROC", "ECE"]
MANEUVER_METRICS_NOTE = ("Per class: precision and recall at the maneuver of the point prediction (the argmax "
                         "of each head), one-vs-rest AUROC of the predicted probability (0.5: no better than "
                         "chance), and per head the expected calibration error of the top label (10 bins). "
                         "Keep samples are weighted as in \"overall\".")


def _number(v: Any) -> float | None:
    """A finite number from a JSON value, else None (a malformed or older file shows a dash)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return None
    return float(v)


def maneuver_metric_rows(evaluation: dict[str, Any]) -> list[list[str]]:
    """Rows of ``MANEUVER_METRICS_HEADER`` from an evaluation's ``maneuver_metrics`` (one per head and
    class, the head's ECE on its first row); [] when it has none (no maneuver module, older JSON)."""
    metrics = evaluation.get("maneuver_metrics")
    if not isinstance(metrics, dict):
        return []
    rows: list[list[str]] = []
    for key, title in (("lat", "lateral"), ("lon", "longitudinal")):
        head = metrics.get(key)
        if not isinstance(head, dict):
            continue
        parts: dict[str, dict[str, Any]] = {}
        for k in ("precision", "recall", "auroc"):
            part = head.get(k)
            parts[k] = part if isinstance(part, dict) else {}
        names = list(dict.fromkeys(name for part in parts.values() for name in part))
        for i, name in enumerate(names):
            rows.append([title if i == 0 else "", name]
                        + [fmt(_number(parts[k].get(name)), 2) for k in ("precision", "recall", "auroc")]
                        + [fmt(_number(head.get("ece")), 3) if i == 0 else ""])
    return rows


def rmse_table(evals: dict[str, dict[str, Any]], subset: str) -> tuple[list[str], list[list[str]]]:
    """Rows per model: n, RMSE 1–5 s (m, "± half-width" of its 95 % vehicle-bootstrap interval where the
    evaluation has one), ADE, FDE, NLL at 5 s.

    A best RMSE is bold only where the evaluations *show* it is best: every model of the column has an
    interval and the lowest one's lies entirely below all the others (non-overlapping 95 % intervals, a
    conservative test; the benchmark's tables use the sharper paired test). Without intervals, nothing
    is bold: a lower number alone is no evidence.
    """
    header = ["model", "n", "1 s", "2 s", "3 s", "4 s", "5 s", "ADE", "FDE", "NLL 5 s"]
    rows, values, intervals = [], [], []
    for label, ev in evals.items():
        entry = ev["subsets"].get(subset) or {}
        n, rmse = F.subset_stats(ev, subset)
        nll = entry.get("nll") or [None] * 5
        ci = _intervals(entry.get("rmse_ci"), len(rmse))
        values.append(rmse)
        intervals.append(ci)
        rows.append([label, str(n)] + [fmt(v) + (f" ± {(c[1] - c[0]) / 2:.2f}" if np.isfinite(v) and c else "")
                                       for v, c in zip(rmse, ci)] + [
            fmt(entry.get("ade") if n else None), fmt(entry.get("fde") if n else None),
            fmt(nll[-1] if n and nll else None)])
    for k in range(len(values[0]) if values else 0):
        best = _separated_best([v[k] for v in values], [c[k] for c in intervals])
        if best is not None:
            rows[best][2 + k] = f"**{fmt(values[best][k])}**" + rows[best][2 + k][len(fmt(values[best][k])):]
    return header, rows


def _intervals(raw: Any, n: int) -> list[tuple[float, float] | None]:
    """An evaluation's ``rmse_ci`` as (low, high) per horizon; None where absent or malformed."""
    out: list[tuple[float, float] | None] = [None] * n
    if isinstance(raw, list):
        for k, c in enumerate(raw[:n]):
            if isinstance(c, (list, tuple)) and len(c) == 2 and all(isinstance(x, (int, float)) for x in c):
                out[k] = (float(c[0]), float(c[1]))
    return out


def _separated_best(values: list[float], intervals: list[tuple[float, float] | None]) -> int | None:
    """The model whose interval lies below every other model's (all with a value need an interval)."""
    present = [i for i, v in enumerate(values) if np.isfinite(v)]
    known = {i: iv for i in present if (iv := intervals[i]) is not None}
    if len(present) < 2 or len(known) < len(present):
        return None
    best = min(present, key=lambda i: values[i])
    if all(known[best][1] < known[i][0] for i in present if i != best):
        return best
    return None


def write_report(root: str | Path, out: str | Path | None = None, data: str | Path | None = None,
                 scenes: bool = True, scene_model: str | None = None, max_scene_samples: int = 2048) -> Path:
    """Write ``report.html`` and ``figures/*.png`` into ``out`` (default ``root/report``); returns the HTML path."""
    root = Path(root)
    out = Path(out) if out is not None else root / "report"
    results, table_files = discover(root)
    if not results and not table_files:
        raise InputError(root, "found no evaluation JSON, metrics.jsonl, checkpoint or table under it")
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    page = Page(title=f"trajpool report — {root.resolve().name}")
    page.paragraph(f"Results found under {root}: {len(results)} run(s) or evaluation file(s). "
                   "RMSE in metres at exactly 1–5 s (or the averaged-bucket convention where the evaluation says so); "
                   "NLL in nats per step (Cartesian metres).", cls="note")
    written: list[Path] = []
    progress = Progress(None, "report", "figure")  # a few seconds: matplotlib, the scene model's pass

    def emit(fig, name: str, caption: str) -> None:
        png = F.figure_png(fig)
        with atomic_path(fig_dir / f"{name}.png") as tmp:
            tmp.write_bytes(png)
        written.append(fig_dir / f"{name}.png")
        page.image(png, caption)
        progress.update(1, figure=name)

    evals = {r.label: r.evaluation for r in results if r.evaluation is not None}
    if evals:
        _evaluations(page, emit, evals)
        _maneuver_recognition(page, emit, evals)

    _generalisation(page, emit, root)

    if table_files:
        _benchmark_tables(page, table_files)

    curves = {r.label: r.metrics for r in results if r.metrics}
    if curves:
        page.heading("Training curves")
        emit(F.training_curves(curves), "training_curves", "loss and validation RMSE during training")

    if scenes:
        _scenes(page, emit, results, data, scene_model, max_scene_samples)

    readme = root / "README.md"
    if readme.exists():  # the benchmark's record of commands, versions and machine
        page.heading("How these results were made")
        page.code(readme.read_text()[:20000])

    page.heading("Files")
    page.paragraph("The same figures as PNG files: " + ", ".join(p.name for p in written) + f" (in {fig_dir}).",
                   cls="note")
    html_path = out / "report.html"
    write_text_atomic(html_path, page.render())
    progress.close()
    log.debug("report written to %s (%d figures)", html_path, len(written))
    return html_path


def _evaluations(page: Page, emit, evals: dict[str, dict[str, Any]]) -> None:
    """RMSE against horizon and per maneuver class (figures), then the RMSE tables of every subset."""
    horizons = sorted({str(ev.get("horizon", "deo")) for ev in evals.values()})
    page.heading("RMSE against horizon")
    page.paragraph(f"Horizon convention: {', '.join(horizons)}. Dashed: without maneuver recognition.",
                   cls="note")
    emit(F.rmse_vs_horizon(evals, ("overall",)), "rmse_horizon_overall", "RMSE (m) against horizon, overall")
    emit(F.rmse_vs_horizon(evals, F.SUBSETS[1:]), "rmse_horizon_classes",
         "RMSE (m) against horizon per maneuver class")
    page.heading("RMSE per maneuver class")
    for h in (3, 5):
        emit(F.rmse_bars(evals, h), f"rmse_bars_{h}s", f"RMSE (m) at {h} s per maneuver class")
    page.heading("Tables")
    page.paragraph("RMSE (m) ± the half-width of its 95 % bootstrap interval over vehicles, where the "
                   "evaluation has one. Bold only where the lowest interval lies below every other: a lower "
                   "number alone is not shown as better.", cls="note")
    for label, ev in evals.items():
        for warning in ev.get("warnings") or []:
            page.paragraph(f"{label}: {warning}", cls="note")
    for subset in F.SUBSETS:
        header, rows = rmse_table(evals, subset)
        page.heading(f"{subset}", level=3)
        page.table(header, rows)


def _maneuver_recognition(page: Page, emit, evals: dict[str, dict[str, Any]]) -> None:
    """Maneuver accuracy, confusion matrices and the per-class metrics, for the evaluations that have them."""
    conf = {label: F.confusion_matrices(ev) for label, ev in evals.items()}
    conf = {label: m for label, m in conf.items() if m}
    metric_rows = {label: maneuver_metric_rows(ev) for label, ev in evals.items()}
    metric_rows = {label: rows for label, rows in metric_rows.items() if rows}
    acc_rows = [[label, fmt((ev.get("maneuver_accuracy") or {}).get("lat"), 3),
                 fmt((ev.get("maneuver_accuracy") or {}).get("lon"), 3)]
                for label, ev in evals.items() if isinstance(ev.get("maneuver_accuracy"), dict)]
    if acc_rows or conf or metric_rows:
        page.heading("Maneuver recognition")
        if acc_rows:
            page.table(["model", "lateral accuracy", "longitudinal accuracy"], acc_rows)
        if metric_rows:
            page.paragraph(MANEUVER_METRICS_NOTE, cls="note")
        for label in evals:
            if label in conf:
                safe = "".join(ch if ch.isalnum() else "_" for ch in label)
                emit(F.confusion_figure(label, conf[label]), f"confusion_{safe}",
                     f"{label}: maneuver confusion matrices (rows true, columns predicted)")
            if label in metric_rows:
                page.table(MANEUVER_METRICS_HEADER, metric_rows[label],
                           caption=f"{label}: maneuver recognition per class")


def _benchmark_tables(page: Page, table_files: list[Path]) -> None:
    """The Markdown tables of a benchmark folder, each with its caption."""
    page.heading("Benchmark tables")
    for path in table_files:
        text = path.read_text()
        found = markdown_tables(text)
        if not found:
            continue
        page.heading(path.stem, level=3)
        caption = " ".join(line.strip() for line in text.splitlines()
                           if line.strip() and not line.strip().startswith("|"))
        if caption:
            page.paragraph(caption.replace("**", ""))
        for header, rows in found:
            page.table(header, rows)


def _set_results(folder: Path) -> dict[str, dict[str, Any]]:
    """{variant: evaluation} of one benchmark results folder (``results/<variant>.json``)."""
    out: dict[str, dict[str, Any]] = {}
    for path in sorted(folder.glob("*.json")):
        obj = _load_json(path)
        if is_evaluation(obj):
            out[path.stem] = obj
    return out


def generalisation_table(root: str | Path) -> tuple[list[str], list[list[str]], dict[str, dict[str, float]]] | None:
    """In distribution and cross-scene side by side, for a benchmark folder with ``cross/<set>/``
    (``trajpool benchmark --test-data``): per model and data set the overall RMSE at 5 s (± the
    half-width of its interval) and its ratio to CV at 3 s / 5 s. Returns (header, rows, {set:
    {model: ratio at 5 s}}), or None for a folder without cross-scene sets."""
    sets = [("in distribution" if name == "test" else name, folder) for name, folder in results_folders(root).items()]
    if len(sets) < 2:
        return None
    results = {name: _set_results(folder) for name, folder in sets}
    models = list(dict.fromkeys(m for per_set in results.values() for m in per_set))
    header = ["model"] + [f"{name}: {col}" for name, _ in sets for col in ("RMSE 5 s (m)", "× CV 3 s / 5 s")]
    rows: list[list[str]] = []
    ratios: dict[str, dict[str, float]] = {name: {} for name, _ in sets}
    for model in models:
        row = [model]
        for name, _ in sets:
            ev, cv = results[name].get(model), results[name].get("cv")
            if ev is None:
                row += [DASH, DASH]
                continue
            _, rmse = F.subset_stats(ev, "overall")
            ci = _intervals((ev["subsets"].get("overall") or {}).get("rmse_ci"), len(rmse))
            row.append(fmt(rmse[-1]) + (f" ± {(ci[-1][1] - ci[-1][0]) / 2:.2f}" if ci and ci[-1] else ""))
            if cv is None:
                row.append(DASH)
                continue
            _, base = F.subset_stats(cv, "overall")
            r3, r5 = rmse[2] / base[2], rmse[-1] / base[-1]
            row.append(f"{fmt(r3)} / {fmt(r5)}")
            if math.isfinite(r5):
                ratios[name][model] = float(r5)
        rows.append(row)
    return header, rows, ratios


def _generalisation(page: Page, emit, root: Path) -> None:
    found = generalisation_table(root)
    if found is None:
        return
    header, rows, ratios = found
    page.heading("In distribution and off the training scenes")
    page.paragraph("The same trained models on the test split of their own scenes and on each cross-scene "
                   "set (other seeds, demand, lane-change model or location; never trained on). Below 1 × CV: "
                   "better than constant velocity on that set.", cls="note")
    page.table(header, rows)
    emit(F.ratio_bars(ratios, 5), "generalisation_ratio_5s", "RMSE at 5 s relative to CV, per data set")


def dataset_from_config(config: dict[str, Any] | None, base: Path) -> Path | None:
    """The dataset folder recorded in a run's config (keys ``data``/``dataset``/``data_dir``, nested ok)."""
    if not isinstance(config, dict):
        return None
    stack: list[Any] = [config]
    while stack:
        node = stack.pop()
        if not isinstance(node, dict):
            continue
        for key in ("data", "dataset", "data_dir", "data_path"):
            value = node.get(key)
            if isinstance(value, str):
                for cand in (Path(value), base / value):
                    if cand.is_dir():
                        return cand
        stack.extend(v for v in node.values() if isinstance(v, dict))
    return None


def _scenes(page: Page, emit, results: list[RunResult], data, scene_model, max_samples) -> None:
    """Scene pictures of one model (``scene_model``, else the best with maneuver recognition, else the best):
    per class its median-error and its worst-error test sample."""
    candidates = [r for r in results if r.checkpoint is not None]
    if scene_model is not None:
        candidates = [r for r in candidates if scene_model in (r.label, (r.evaluation or {}).get("model"))]
    if not candidates:
        if scene_model is not None:
            raise InputError(scene_model, "no run with a checkpoint has this label or model name")
        return

    def score(r: RunResult) -> tuple[bool, float]:
        """Models with maneuver modes first (their scenes show the mixture), then the best RMSE at 5 s."""
        ev = r.evaluation or {"subsets": {}}
        _, rmse = F.subset_stats(ev, "overall")
        multimodal = bool(ev.get("maneuvers")) or isinstance(ev.get("maneuver_accuracy"), dict)
        return (not multimodal, float(rmse[-1]) if np.isfinite(rmse[-1]) else math.inf)

    run = min(candidates, key=score)
    checkpoint = run.checkpoint
    assert checkpoint is not None  # every candidate has one
    data_path = Path(data) if data is not None else dataset_from_config(run.config, run.folder)
    page.heading("Scenes")
    if data_path is None:
        page.paragraph("No scene pictures: the dataset was not found (pass --data DATASET).", cls="note")
        log.warning("report: no dataset for scene pictures (pass --data)")
        return
    try:
        picked = scene_samples(checkpoint, data_path, max_samples=max_samples)
    except TrajpoolError:
        raise
    except ImportError as exc:  # a stage not installed yet
        page.paragraph(f"No scene pictures: {exc}", cls="note")
        log.warning("report: no scene pictures: %s", exc)
        return
    page.paragraph(f"Model {run.label} ({checkpoint.name}) on the test split of {data_path}. For each maneuver "
                   "class: a typical sample (median final error) and the worst sample (largest final error). "
                   "Shaded: 1σ and 2σ ellipses at 1–5 s of the most probable modes.", cls="note")
    for cls_name, pair in picked.items():
        samples = [pair["chosen"], pair["worst"]]
        titles = [f"{cls_name}: typical sample {pair['chosen'].index} (final error {pair['chosen_error']:.2f} m)",
                  f"{cls_name}: worst sample {pair['worst'].index} (final error {pair['worst_error']:.2f} m)"]
        emit(scene_figure(samples, titles), f"scene_{cls_name}", f"{cls_name}: typical and worst-case scene")
