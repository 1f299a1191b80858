"""``write_report``: the HTML report + PNGs of a run or benchmark folder (``report.collect`` finds what
is in it).

The page reads from the top: the title and one line naming the best model against the strongest
physics baseline per class, then figures of at most six lines (the five poolings with maneuver
recognition and the strongest baseline; every other variant folded away below), then the tables, the
training curves, the per-sample scenes and the whole scenes (``report.scene_picks``: one frame's vehicles
together, the best model's and the strongest baseline's futures with their overlaps marked).
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any, Callable

import numpy as np

from trajpool.benchmark.layout import results_folders
from trajpool.benchmark.stats import ratio_to_baseline
from trajpool.errors import InputError
from trajpool.evaluate.tables import FIVE
from trajpool.formatting import DASH, fmt
from trajpool.io import atomic_path, write_text_atomic
from trajpool.progress import Progress
from trajpool.report import figures as F
from trajpool.report import summary as S
from trajpool.report.collect import (
    Collected,
    collect,
    dataset_from_config,
    discover,
    is_evaluation,
    load_json,
    recordings,
)
from trajpool.report.curves import training_curves
from trajpool.report.html import Page, markdown_tables
from trajpool.report.naming import MAX_LINES, display, groups, is_physics, main_models, ordered
from trajpool.report.samples import scene_samples
from trajpool.report.scene import scene_figure
from trajpool.report.scene_picks import add_whole_scenes
from trajpool.report.sections import (
    MANEUVER_METRICS_NOTE,
    METRICS_NOTE,
    accuracy_name,
    accuracy_rows,
    detection_table,
    info_rows,
    intervals,
    lat_lon_table,
    maneuver_metric_rows,
    maneuver_metrics_table,
    phase_tables,
    rmse_table,
)

__all__ = ["dataset_from_config", "discover", "generalisation_table", "markdown_tables", "rmse_table", "write_report"]

log = logging.getLogger(__name__)

Emit = Callable[[Any, str, str], None]


def write_report(root: str | Path, out: str | Path | None = None, data: str | Path | None = None,
                 scenes: bool = True, scene_model: str | None = None, max_scene_samples: int = 2048,
                 evaluate: bool = True, eval_stride: int | None = None) -> Path:
    """Write ``report.html`` and ``figures/*.png`` into ``out`` (default ``root/report``); returns the
    HTML path. ``evaluate``: evaluate a folder of runs without baselines here (``report.live``, on the
    test split with keep samples every ``eval_stride``-th frame). ``scenes``: the per-sample and the
    whole-scene pictures (at most ``max_scene_samples`` samples predicted for each kind and set)."""
    root = Path(root)
    out = Path(out) if out is not None else root / "report"
    found = collect(root, out, data, evaluate, eval_stride)
    if not found.evals and not found.curves and not found.checkpoints and not found.tables:
        raise InputError(root, "found no evaluation JSON, metrics.jsonl, checkpoint or table under it")
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    config = next(iter(found.configs.values()), None) if len(found.checkpoints) == 1 else None
    page = Page(title=S.title(found.benchmark, config, recordings(found.data), found.data,
                              f"trajpool report — {root.resolve().name}"))
    written: list[Path] = []
    progress = Progress(None, "report", "figure")  # a few seconds: matplotlib, the scene model's pass

    def emit(fig, name: str, caption: str) -> None:
        png = F.figure_png(fig)
        with atomic_path(fig_dir / f"{name}.png") as tmp:
            tmp.write_bytes(png)
        written.append(fig_dir / f"{name}.png")
        page.image(png, caption)
        progress.update(1, figure=name)

    page.subtitle = _subtitle(found)
    page.lead = S.headline(found.evals, found.strongest, found.pairs) if found.evals else []
    if found.live_note:
        page.lead.append(found.live_note)
    if found.evals:
        _against_baseline(page, found)
        _evaluations(page, emit, found)
        _lateral_longitudinal(page, emit, found)
        _tables(page, found)
        _maneuver_recognition(page, emit, found)
    _generalisation(page, emit, root)
    if found.tables and not found.evals:  # a folder of tables only: what else would show them
        _markdown_tables(page, found.tables)
    if found.curves:
        _curves(page, emit, found)
    if scenes:
        _scenes(page, emit, found, scene_model, max_scene_samples)
        add_whole_scenes(page, emit, found, scene_model, max_scene_samples)
    _provenance(page, found)
    page.heading("Files")
    page.paragraph("The figures as PNG files: " + ", ".join(p.name for p in written) + f" (in {fig_dir})."
                   + (" The benchmark's own tables (Tables I–III in Markdown, CSV, JSON and LaTeX), README and "
                      f"pairs.json are in {root}." if found.benchmark is not None else ""), cls="note")
    for old in set(fig_dir.glob("*.png")) - set(written):  # an earlier report's figures: not this page's
        old.unlink()
    html_path = out / "report.html"
    write_text_atomic(html_path, page.render())
    progress.close()
    log.debug("report written to %s (%d figures)", html_path, len(written))
    return html_path


def _subtitle(found: Collected) -> str:
    """Where the results are, how the test split was sampled, the units."""
    evs = list(found.evals.values())
    stride = next((ev.get("stride") for ev in evs if isinstance(ev.get("stride"), int)), None)
    horizon = {str(ev.get("horizon", "deo")) for ev in evs}
    parts = [f"Results under {found.root}"]
    if found.benchmark is not None and found.benchmark.get("finished"):
        parts.append(f"benchmark finished {found.benchmark['finished']}")
    if stride and stride > 1:
        parts.append(f"test split: every merge, left and right sample, every {stride}th keep sample (reweighted "
                     "in overall)")
    parts.append("RMSE in metres at exactly 1–5 s" if horizon <= {"deo"} else
                 "RMSE in metres, horizon convention " + ", ".join(sorted(horizon)))
    return " · ".join(parts) + "."


def _lines(found: Collected, h: int) -> dict[str, list[str]]:
    """Per subset the variants of the first figures: the main models and the strongest baseline at ``h`` s."""
    main = main_models(found.evals)
    out = {}
    for s in F.SUBSETS:
        names = found.strongest.get(s) or []
        base = names[h - 1] if len(names) >= h else None
        out[s] = main + ([base] if base in found.evals and base not in main else [])
    return out


def _against_baseline(page: Page, found: Collected) -> None:
    """The best model per class against the strongest physics baseline, every variant's ratio, the pairs."""
    table = S.headline_table(found.evals, found.strongest, found.pairs)
    if table is None:
        return
    page.heading("Against the strongest physics baseline")
    page.paragraph("Per class, the physics baseline (CV, CV (2-point), CV (speed at t), CA (Kalman)) with the "
                   "lowest RMSE at that horizon. Intervals: 95 %, from a bootstrap over training seeds (where a "
                   "variant has several) and then vehicles; a ratio's interval is its paired difference's interval "
                   "divided by the baseline's RMSE. Verdict: the paired test of the pairs table, Holm-adjusted over "
                   "all its pairs (tie: not called different); a class of fewer than 30 vehicles (⚠) is never called "
                   "different.",
                   cls="note")
    page.table(*table)
    names = list(found.evals)
    ratios = S.ratio_table(found.ratio, [n for n in names if n in main_models(names)])
    if ratios:
        page.table(*ratios, caption="RMSE / the strongest physics baseline at 3 s / 5 s (below 1: better than "
                   "every physics baseline)")
    rest = S.ratio_table(found.ratio, [n for n in names if n not in main_models(names)])
    if rest and rest[1]:
        with page.details("Every other variant relative to the strongest physics baseline"):
            page.table(*rest)
    best = S.best_model(found.evals)
    pairs = S.pairs_table(found.pairs or [], best, [n for n in names if n != best]) if best else None
    if pairs:
        with page.details(f"{display(best or '')} paired with every other variant (RMSE difference, m)"):
            page.paragraph("Negative: it is lower. Bold: called different (the interval excludes zero and the "
                           "Holm-adjusted p-value is below 0.05).", cls="note")
            page.table(*pairs)


def _evaluations(page: Page, emit: Emit, found: Collected) -> None:
    """RMSE against horizon and bars at 3 s and 5 s: the main models and the strongest baseline, then
    every other group of variants folded away."""
    evals = found.evals
    page.heading("RMSE against horizon")
    main = main_models(evals)
    who = "The five poolings with maneuver recognition" if set(main) <= set(FIVE) and len(main) == 5 else \
        "The models"
    page.paragraph(f"{who} and, per class, the strongest physics baseline "
                   "at 5 s (black or grey, dashed). Panel titles: the samples evaluated and how many distinct "
                   "vehicles they come from (the unit the intervals resample).", cls="note")
    lines = _lines(found, 5)
    emit(F.rmse_vs_horizon(evals, ("overall",), lines), "rmse_horizon_overall", "RMSE (m) against horizon, overall")
    emit(F.rmse_vs_horizon(evals, F.SUBSETS[1:], lines), "rmse_horizon_classes",
         "RMSE (m) against horizon per maneuver class")
    for h in (3, 5):
        emit(F.rmse_bars(evals, h, F.SUBSETS, _lines(found, h)), f"rmse_bars_{h}s",
             f"RMSE (m) at {h} s per maneuver class, with 95 % intervals")
    for k, (title, names) in enumerate(groups(evals)):
        with page.details(f"RMSE of {title}"):
            per = {s: names for s in F.SUBSETS}
            emit(F.rmse_vs_horizon(evals, F.SUBSETS, per), f"rmse_horizon_group{k + 1}",
                 f"RMSE (m) against horizon: {title}")
            emit(F.rmse_bars(evals, 5, F.SUBSETS, per), f"rmse_bars_5s_group{k + 1}", f"RMSE (m) at 5 s: {title}")


def _lateral_longitudinal(page: Page, emit: Emit, found: Collected) -> None:
    """The RMSE split into its lateral (across the lanes) and longitudinal (along the road) parts."""
    tables = {s: t for s in F.SUBSETS if (t := lat_lon_table(found.evals, s)) is not None}
    if not tables:
        return
    page.heading("Lateral and longitudinal error")
    page.paragraph("RMSE² = lateral² + longitudinal² at every horizon: a lane change is a lateral error, a speed "
                   "change a longitudinal one.", cls="note")
    emit(F.horizon_grid(found.evals, F.SUBSETS, _lines(found, 5), (("rmse_lat", "lateral RMSE (m)"),
                                                                   ("rmse_lon", "longitudinal RMSE (m)"))),
         "rmse_lateral_longitudinal", "Lateral (top) and longitudinal (bottom) RMSE (m) against horizon")
    for s, (header, rows) in tables.items():
        summary = f"{F.subset_title(found.evals, s)}: total (lateral / longitudinal) RMSE, m"
        with page.details(summary, open_=s == "overall"):
            page.table(header, rows)
    main = [n for s in F.SUBSETS for n in _lines(found, 5)[s]]
    phases = phase_tables(found.evals, list(dict.fromkeys(main)))
    if phases:
        page.heading("Lane changes by phase", level=3)
        page.paragraph("The samples of each lane-change class by the time from t to the vehicle's crossing into "
                       "the new lane (intention before it, execution after): RMSE at 3 s / 5 s (m), in brackets its "
                       "lateral / longitudinal parts at 5 s.", cls="note")
        for cls, header, rows in phases:
            page.table(header, rows, caption=cls)
        rest = phase_tables(found.evals, [n for n in found.evals if n not in main])
        if rest:
            with page.details("Every other variant by phase"):
                for cls, header, rows in rest:
                    page.table(header, rows, caption=cls)


def _tables(page: Page, found: Collected) -> None:
    """Per subset every variant's RMSE with intervals and the multimodal metrics."""
    page.heading("Tables")
    page.paragraph("RMSE (m) ± the half-width of its 95 % interval. Bold only where the lowest interval lies below "
                   "every other (a conservative reading; the paired test is above). " + METRICS_NOTE, cls="note")
    for name, ev in found.evals.items():
        for warning in ev.get("warnings") or []:
            page.paragraph(f"{display(name)}: {warning}", cls="note")
    for subset in F.SUBSETS:
        header, rows = rmse_table(found.evals, subset, display)
        with page.details(F.subset_title(found.evals, subset), open_=subset == "overall"):
            page.table(header, rows)


def _maneuver_recognition(page: Page, emit: Emit, found: Collected) -> None:
    """Maneuver accuracy (one, named), lane-change detection, confusion matrices and per-class metrics."""
    evals = found.evals
    acc = accuracy_rows(evals)
    detection = detection_table(evals)
    having = [n for n, ev in evals.items() if F.confusion_matrices(ev) or maneuver_metric_rows(ev)]
    if not (acc or detection or having):
        return
    page.heading("Maneuver recognition")
    if acc:
        which = sorted({accuracy_name(ev) for ev in evals.values() if isinstance(ev.get("maneuver_accuracy"), dict)})
        page.paragraph("Accuracy of the maneuver of the point prediction (the argmax of each head), "
                       + "; ".join(which) + ". The confusion matrices below give the same accuracy.", cls="note")
        page.table(["model", "lateral accuracy", "longitudinal accuracy"], acc)
    if detection:
        header, rows, rate = detection
        page.paragraph("Lane-change detection: the lateral head's probability of the direction thresholded where "
                       f"{fmt(100 * rate if rate is not None else None, 0)} % of the keep samples exceed it (a fixed "
                       "false-alarm rate); a change is detected when a sample before its crossing exceeds it, and the "
                       "lead time is how long before the crossing that first happened.", cls="note")
        page.table(header, rows)
    main = [n for n in having if n in main_models(evals)]
    rest = [n for n in having if n not in main]
    if main:
        _confusion(page, emit, main, evals, "confusion")
    for k, i in enumerate(range(0, len(rest), MAX_LINES)):
        names = rest[i:i + MAX_LINES]
        with page.details(f"Maneuver recognition of {', '.join(display(n) for n in names)}"):
            _confusion(page, emit, names, evals, f"confusion_group{k + 1}")


def _confusion(page: Page, emit: Emit, names: list[str], evals: dict[str, dict[str, Any]], file: str) -> None:
    """The variants' confusion matrices in one figure (the keep-reweighted ones where the evaluation has
    them: the matrices the accuracy is computed from) and their per-class metrics in one table."""
    entries: dict[str, F.ConfusionEntry] = {}
    for name in names:
        weighted, raw = F.confusion_matrices(evals[name], weighted=True), F.confusion_matrices(evals[name])
        if weighted or raw:
            entries[name] = (weighted or raw, raw or None, evals[name].get("maneuver_accuracy"))
    if entries:
        weighted_any = any(F.confusion_matrices(evals[n], weighted=True) for n in entries)
        which = "with the keep samples reweighted as in overall" if weighted_any else "of the samples evaluated"
        emit(F.confusion_grid(entries, accuracy_name(evals[next(iter(entries))], short=True)), file,
             f"Maneuver confusion matrices (rows true, columns predicted): the share of each true maneuver {which}, "
             "in brackets the samples evaluated")
    table = maneuver_metrics_table(evals, names)
    if table:
        page.paragraph(MANEUVER_METRICS_NOTE + " Each cell: precision / recall / AUROC.", cls="note")
        page.table(*table)


def _markdown_tables(page: Page, table_files: list[Path]) -> None:
    """The Markdown tables of a folder that holds nothing else, each with its caption."""
    page.heading("Tables")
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
        obj = load_json(path)
        if is_evaluation(obj):
            out[path.stem] = obj
    return out


def generalisation_table(root: str | Path) -> tuple[list[str], list[list[str]], dict[str, dict[str, float]]] | None:
    """In distribution and cross-scene side by side, for a benchmark folder with ``cross/<set>/``
    (``trajpool benchmark --test-data``): per model and data set the overall RMSE at 5 s (± the
    half-width of its interval) and its ratio to the set's strongest physics baseline at 3 s / 5 s.
    Returns (header, rows, {set: {model: ratio at 5 s}}), or None for a folder without cross-scene sets."""
    sets = [("in distribution" if name == "test" else name, folder) for name, folder in results_folders(root).items()]
    if len(sets) < 2:
        return None
    results = {name: _set_results(folder) for name, folder in sets}
    strongest = {name: ratio_to_baseline(res)["ratio"] if any(map(is_physics, res)) else {}
                 for name, res in results.items()}
    models = ordered(m for per_set in results.values() for m in per_set)
    header = ["model"] + [f"{name}: {col}" for name, _ in sets for col in ("RMSE 5 s (m)", "× baseline 3 s / 5 s")]
    rows: list[list[str]] = []
    ratios: dict[str, dict[str, float]] = {name: {} for name, _ in sets}
    for model in models:
        row = [display(model)]
        for name, _ in sets:
            ev = results[name].get(model)
            if ev is None:
                row += [DASH, DASH]
                continue
            _, rmse = F.subset_stats(ev, "overall")
            ci = intervals((ev["subsets"].get("overall") or {}).get("rmse_ci"), len(rmse))
            row.append(fmt(rmse[-1]) + (f" ± {(ci[-1][1] - ci[-1][0]) / 2:.2f}" if ci and ci[-1] else ""))
            per = (strongest[name].get(model) or {}).get("overall") or [None] * 5
            row.append(f"{fmt(per[2])} / {fmt(per[4])}" if any(v is not None for v in per) else DASH)
            if isinstance(per[4], (int, float)) and math.isfinite(per[4]):
                ratios[name][model] = float(per[4])
        rows.append(row)
    return header, rows, ratios


def _generalisation(page: Page, emit: Emit, root: Path) -> None:
    found = generalisation_table(root)
    if found is None:
        return
    header, rows, ratios = found
    page.heading("In distribution and off the training scenes")
    page.paragraph("The same trained models on the test split of their own scenes and on each cross-scene set "
                   "(other seeds, demand, lane-change model or location; never trained on). Below 1: better than "
                   "every physics baseline on that set.", cls="note")
    page.table(header, rows)
    names = main_models(m for per in ratios.values() for m in per)
    emit(F.ratio_bars({s: {m: v for m, v in per.items() if m in names} for s, per in ratios.items()}, 5),
         "generalisation_ratio_5s", "RMSE at 5 s relative to the strongest physics baseline, per data set")


def _curves(page: Page, emit: Emit, found: Collected) -> None:
    page.heading("Training curves")
    main = [n for n in main_models(found.curves) if n in found.curves]
    emit(training_curves({n: found.curves[n] for n in main}), "training_curves",
         "Loss of each training phase and validation RMSE: " + ", ".join(display(n) for n in main))
    for k, (title, names) in enumerate(groups(found.curves)):
        with page.details(f"Training curves of {title}"):
            emit(training_curves({n: found.curves[n] for n in names}), f"training_curves_group{k + 1}",
                 f"Training curves: {title}")


def _scenes(page: Page, emit: Emit, found: Collected, scene_model: str | None, max_samples: int) -> None:
    """Scene pictures of one model (``scene_model``, else the best with maneuver recognition, else the best):
    per class its median-error and its worst-error test sample."""
    candidates = {n: paths[0] for n, paths in found.checkpoints.items()}
    if scene_model is not None:
        candidates = {n: p for n, p in candidates.items()
                      if scene_model in (n, display(n), (found.evals.get(n) or {}).get("model"))}
        if not candidates:
            raise InputError(scene_model, "no run with a checkpoint has this label or model name")
    if not candidates:
        return

    def score(name: str) -> tuple[bool, float]:
        """Models with maneuver modes first (their scenes show the mixture), then the best RMSE at 5 s."""
        ev = found.evals.get(name) or {"subsets": {}}
        _, rmse = F.subset_stats(ev, "overall")
        multimodal = bool(ev.get("maneuvers")) or isinstance(ev.get("maneuver_accuracy"), dict)
        return not multimodal, float(rmse[-1]) if np.isfinite(rmse[-1]) else math.inf

    name = min(candidates, key=score)
    checkpoint = candidates[name]
    page.heading("Scenes")
    if found.data is None:
        page.paragraph("No scene pictures: the dataset was not found (pass --data DATASET).", cls="note")
        log.warning("report: no dataset for scene pictures (pass --data)")
        return
    try:
        picked = scene_samples(checkpoint, found.data, max_samples=max_samples)
    except ImportError as exc:  # a stage not installed yet
        page.paragraph(f"No scene pictures: {exc}", cls="note")
        log.warning("report: no scene pictures: %s", exc)
        return
    page.paragraph(f"{display(name)} ({checkpoint}) on the test split of {found.data}, one metre the same length "
                   "along and across the road. For each maneuver class: a typical sample (median final error) and "
                   "the worst (largest final error). Shaded: 1σ and 2σ ellipses at 1–5 s of the most probable modes.",
                   cls="note")
    for cls_name, pair in picked.items():
        titles = [f"{cls_name} · {kind} (final error {pair[f'{key}_error']:.2f} m) · {s.where} · {s.truth}"
                  for kind, key in (("typical", "chosen"), ("worst", "worst")) for s in [pair[key]]]
        emit(scene_figure([pair["chosen"], pair["worst"]], titles), f"scene_{cls_name}",
             f"{cls_name}: typical and worst-case scene")


def _provenance(page: Page, found: Collected) -> None:
    """How the results were made: the benchmark's command, budget and machine, or the run's config."""
    bench = found.benchmark
    if bench is not None:
        spec, machine = bench.get("spec") or {}, bench.get("machine") or {}
        rows = info_rows([("command", bench.get("command")), ("started / finished",
                          f"{bench.get('started')} / {bench.get('finished')}"), ("recipe", spec.get("recipe")),
                          ("data", bench.get("data")), ("cross-scene sets", ", ".join(spec.get("test_data") or [])),
                          ("training seeds", ", ".join(map(str, bench.get("seeds") or []))),
                          ("epochs / max steps / stride", f"{spec.get('epochs')} / {spec.get('max_steps')} / "
                           f"{spec.get('stride')}"), ("test stride (keep samples)", spec.get("eval_stride")),
                          ("bootstrap resamples / seed", f"{spec.get('bootstrap')} / {spec.get('ci_seed')}"),
                          ("overrides", " ".join(spec.get("overrides") or [])),
                          ("machine", ", ".join(f"{k} {v}" for k, v in machine.items() if v is not None))])
    elif len(found.configs) == 1:
        train = next(iter(found.configs.values())).get("train") or {}
        rows = info_rows([(k, train.get(k)) for k in ("model", "data", "seed", "lr", "batch_size", "mse_epochs",
                                                      "nll_epochs", "max_steps", "stride")])
    else:
        return
    page.heading("How these results were made")
    page.table(None, rows, cls="info")
