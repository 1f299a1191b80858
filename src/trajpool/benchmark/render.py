"""Every Markdown table and README of a benchmark folder, and ``tabulate``, which writes one evaluated
dataset's tables (Tables I–III, the ratio to the strongest physics baseline and to CV, the paired
comparisons, the scene metrics) into it. Numbers come from ``stats`` and the results; this module only
formats and writes them."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from trajpool.benchmark.stats import pairwise, ratio_to_baseline, ratio_to_cv
from trajpool.data.dataset import Dataset
from trajpool.evaluate.phases import PHASES
from trajpool.evaluate.samples import SampleErrors
from trajpool.evaluate.tables import DISPLAY, MIN_VEHICLES, Table, paper_tables, to_markdown, write_tables
from trajpool.formatting import DASH, fmt
from trajpool.io import write_json_atomic, write_text_atomic


def ratio_markdown(ratios: dict[str, dict[str, list[float | None]]], title: str) -> str:
    """RMSE / CV at 3 s and 5 s per variant and subset: < 1 beats constant velocity."""
    if not ratios:
        return ""
    subsets = list(next(iter(ratios.values())))
    lines = [f"**{title}** RMSE relative to constant velocity at 3 s / 5 s (below 1: better than CV).", "",
             "| variant | " + " | ".join(subsets) + " |", "|---|" + "---:|" * len(subsets)]
    for variant, per in ratios.items():
        cells = [f"{fmt(per[s][2])} / {fmt(per[s][4])}" for s in subsets]
        lines.append(f"| {variant} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def baseline_markdown(ratio: dict[str, Any], title: str) -> str:
    """RMSE / the strongest physics baseline of the set at 3 s / 5 s per variant and subset, the baseline
    named per column (below 1: better than every physics baseline there)."""
    if not ratio or not ratio.get("baseline"):
        return ""
    subsets = list(ratio["baseline"])
    named = [f"{s} (÷ {DISPLAY.get(ratio['baseline'][s][2], '—')} / {DISPLAY.get(ratio['baseline'][s][4], '—')})"
             for s in subsets]
    lines = [f"**{title}** RMSE relative to the strongest physics baseline of the set at 3 s / 5 s, named in each "
             "column (below 1: better than every physics baseline).", "",
             "| variant | " + " | ".join(named) + " |", "|---|" + "---:|" * len(subsets)]
    for variant, per in ratio["ratio"].items():
        cells = [f"{fmt(per[s][2])} / {fmt(per[s][4])}" for s in subsets]
        lines.append(f"| {variant} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def axes_markdown(results: dict[str, dict], title: str) -> str:
    """Total RMSE with its lateral (across the lanes) and longitudinal part per variant and class at 3 s
    and 5 s: where a lane change is lost, across the road or along it."""
    subsets = ("overall", "keep", "merge", "left", "right")
    lines = [f"**{title}** RMSE at 3 s / 5 s (m): total, then (lateral, longitudinal); "
             "total² = lateral² + longitudinal².", "",
             "| variant | " + " | ".join(subsets) + " |", "|---|" + "---:|" * len(subsets)]
    for variant, r in results.items():
        cells = []
        for name in subsets:
            e = r["subsets"].get(name, {})
            lat, lon = e.get("rmse_lat") or [None] * 5, e.get("rmse_lon") or [None] * 5
            cells.append(" / ".join(f"{fmt(e['rmse'][k])} ({fmt(lat[k])}, {fmt(lon[k])})" for k in (2, 4)))
        lines.append(f"| {variant} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def conventions_markdown(results: dict[str, dict], title: str) -> str:
    """Per variant with the nine maneuver modes, RMSE at 5 s per class (lateral part in brackets) of Deo's most
    probable mode (the headline), the mixture mean and the most probable mode of the true lateral maneuver
    (a diagnostic that reads the label: what a perfect lateral choice would give); "" without any."""
    have = {v: r["point_conventions"] for v, r in results.items() if r.get("point_conventions")}
    if not have:
        return ""
    subsets = ("overall", "keep", "merge", "left", "right")
    lines = [f"**{title}** point conventions, RMSE at 5 s (lateral part) in m: the most probable mode (Deo's, "
             "the headline) · the mixture mean · the most probable mode of the true lateral maneuver (reads the "
             "label: the gain a perfect lateral choice would bring).", "",
             "| variant | " + " | ".join(subsets) + " |", "|---|" + "---:|" * len(subsets)]
    for variant, conv in have.items():
        cells = []
        for name in subsets:
            parts = [results[variant]["subsets"][name]] + [conv[c][name] for c in ("mixture_mean", "true_lateral_mode")]
            cells.append(" · ".join(f"{fmt(e['rmse'][4])} ({fmt((e.get('rmse_lat') or [None] * 5)[4])})"
                                    for e in parts))
        lines.append(f"| {variant} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def phases_markdown(results: dict[str, dict], title: str) -> str:
    """Per lane-change class, each variant's lateral RMSE at 3 s / 5 s and total at 5 s by the time from the
    sample to the crossing (``evaluate.phases``); "" when no result has the phases."""
    have = {v: r["phases"] for v, r in results.items() if r.get("phases")}
    if not have:
        return ""
    heads = {"before_2s": "more than 2 s before", "last_2s": "last 2 s before", "first_2s_after": "first 2 s after",
             "after_2s": "2–5 s after"}
    out = [f"**{title}** lane changes by phase (time from the sample to the lane crossing): lateral RMSE at "
           "3 s / 5 s, then the total at 5 s (m); n samples / vehicles in the header.", ""]
    first = next(iter(have.values()))
    for cls_name, per_phase in first.items():
        cols = [f"{heads[p]} (n {per_phase[p]['n']} / {per_phase[p]['vehicles']})" for p in PHASES]
        out += [f"*{cls_name}*", "", "| variant | " + " | ".join(cols) + " |", "|---|" + "---:|" * len(cols)]
        for variant, phases in have.items():
            cells = [f"{fmt(e['rmse_lat'][2])} / {fmt(e['rmse_lat'][4])}; {fmt(e['rmse'][4])}"
                     for e in (phases[cls_name][p] for p in PHASES)]
            out.append(f"| {variant} | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def detection_markdown(results: dict[str, dict], title: str) -> str:
    """Lane-change detection per variant with maneuver heads: recall at a 5 % false-alarm rate on keep samples
    and the mean lead time, with their 95 % intervals; "" when no variant has it."""
    have = {v: (r.get("maneuver_metrics") or {}).get("lat", {}).get("detection") for v, r in results.items()}
    have = {v: d for v, d in have.items() if d}
    if not have:
        return ""

    def cell(d: dict[str, Any], key: str, cls_name: str, digits: int) -> str:
        ci = (d.get(f"{key}_ci") or {}).get(cls_name)
        value = d["recall" if key == "recall" else "lead_time_s"].get(cls_name)
        return fmt(value, digits) + (f" [{fmt(ci[0], digits)}, {fmt(ci[1], digits)}]" if ci else "")

    classes = ("merge", "left", "right")
    lines = [f"**{title}** lane-change detection: the lateral head's probability of the direction above the "
             "threshold that 5 % of keep samples exceed; recall (share of lane changes recognised before the "
             "crossing) and mean lead time (s before the crossing when first recognised), 95 % intervals.", "",
             "| variant | " + " | ".join(f"{c} recall | {c} lead (s)" for c in classes) + " |",
             "|---|" + "---:|" * (2 * len(classes))]
    for variant, d in have.items():
        cells = [f"{cell(d, 'recall', c, 2)} | {cell(d, 'lead_time', c, 1)}" for c in classes]
        lines.append(f"| {variant} (events {' / '.join(str(d['events'][c]) for c in classes)}) | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def pairwise_markdown(rows: list[dict[str, Any]], horizon: int = 5) -> str:
    """The pairs called different per subset at ``horizon`` s (Holm-adjusted over the table), then how
    many tie; a subset of too few vehicles is flagged."""
    tests = len(rows)
    lines = [f"**Paired comparisons at {horizon} s** (RMSE difference with its 95 % interval from a two-level "
             "bootstrap over training seeds and vehicles on the same test samples; a pair is listed only when the "
             f"interval excludes zero and its p-value, Holm-adjusted over all {tests} tests of this table, is below "
             "0.05; raw and adjusted p-values in pairs.json).", ""]
    for subset in dict.fromkeys(r["subset"] for r in rows):
        sel = [r for r in rows if r["subset"] == subset and r["horizon_s"] == horizon]
        sig = [r for r in sel if r["verdict"] != "tie"]
        parts = []
        for r in sorted(sig, key=lambda r: -abs(r["difference_m"])):
            win, lose = (r["a"], r["b"]) if r["verdict"] == "a better" else (r["b"], r["a"])
            d = abs(r["difference_m"])
            lo, hi = sorted(abs(v) for v in r["ci"])
            parts.append(f"{DISPLAY.get(win, win)} < {DISPLAY.get(lose, lose)} by {d:.2f} [{lo:.2f}, {hi:.2f}], "
                         f"p_Holm {r['p_holm']:.2g}")
        small = any(r.get("small") for r in sel)
        vehicles = next((r.get("vehicles") for r in sel), None)
        flag = f" ⚠ {vehicles} vehicles: too few to call any pair different." if small else ""
        lines.append(f"- *{subset}*: " + ("; ".join(parts) if parts else "no difference called")
                     + f" ({len(sel) - len(sig)} of {len(sel)} pairs tie).{flag}")
    return "\n".join(lines) + "\n"


def scenes_markdown(results: dict[str, dict], title: str) -> str:
    """The scene table (``evaluate.scenes``): per variant minSADE and minSFDE of its K = 1 and K = 9 joint
    modes and the overlap rate of its most likely futures (scenes, neighbouring pairs), 95 % intervals;
    the recorded futures' overlap rate once, below. A set without any scene says so."""
    have = {v: r["scenes"] for v, r in results.items() if (r.get("scenes") or {}).get("n_scenes")}
    if not have:
        notes = {(r.get("scenes") or {}).get("note") for r in results.values()} - {None}
        return f"**{title}** scenes: none" + (f" ({next(iter(notes))})" if notes else "") + ".\n"
    first = next(iter(have.values()))
    ks = [str(k) for k in first["K"]]

    def cell(value: float | None, ci: list[float] | None) -> str:
        return fmt(value) + (f" [{fmt(ci[0])}, {fmt(ci[1])}]" if ci else "")

    hood = first.get("neighbourhood") or {}
    per = first["vehicles_per_scene"]
    cols = [f"minSADE_{k} (m)" for k in ks] + [f"minSFDE_{k} (m)" for k in ks] + ["overlap: scenes",
                                                                                  "overlap: neighbouring pairs"]
    lines = [f"**{title}** scenes: {first['n_scenes']} frames t ≡ 0 mod {first['stride']} of the {first['split']} "
             f"split with at least two of its vehicles that have the full 5 s of future ({fmt(per['mean'], 1)} "
             f"vehicles a scene, at most {per['max']}). Joint modes: the product of each vehicle's marginal modes, "
             f"the K = {', '.join(ks)} most probable; minSADE / minSFDE: over them, the lowest mean over the scene's "
             "vehicles of ADE / FDE at 5 s, averaged over scenes. Overlap: the most probable joint mode's "
             "length × width boxes intersect at a step, as a share of scenes (any pair) and of neighbouring "
             f"pairs (|Δx| ≤ {fmt(hood.get('d_lat'))} m, |Δy| ≤ {fmt(hood.get('d_lon'))} m at t). 95 % intervals: "
             "bootstrap over scenes (two-level over training seeds and scenes where a variant has several).", "",
             "| variant | " + " | ".join(cols) + " |", "|---|" + "---:|" * len(cols)]
    for variant, sc in have.items():
        cells = [cell(sc["minSADE"][k], sc["minSADE_ci"][k]) for k in ks] + \
            [cell(sc["minSFDE"][k], sc["minSFDE_ci"][k]) for k in ks] + \
            [cell(sc["overlap_rate"][key], sc["overlap_rate_ci"][key]) for key in ("scenes", "pairs")]
        lines.append(f"| {variant} | " + " | ".join(cells) + " |")
    rate = first["overlap_rate"]
    lines += ["", f"Recorded futures (the same boxes, a check of them and of the data): overlap in "
                  f"{fmt(rate['recorded_scenes'])} of the scenes and {fmt(rate['recorded_pairs'])} of the neighbouring "
                  f"pairs ({first['neighbour_pairs']} neighbouring pairs of {first['pairs']})."]
    return "\n".join(lines) + "\n"


@dataclass
class Tabulated:
    """What ``tabulate`` wrote for one evaluated dataset, for the benchmark's README."""

    tables: list[Table]
    ratios: dict[str, dict[str, list[float | None]]]
    ratio_md: str  # "" without cv
    pairs_md: str  # "" without bootstrap
    baseline: dict[str, Any] | None = None  # ``stats.ratio_to_baseline`` (None without physics baselines)
    baseline_md: str = ""
    lane_md: str = ""  # RMSE across / along the road, lane changes by phase, detection
    scenes_md: str = ""  # the scene metrics (scenes.md)


def tabulate(results: dict[str, dict], errors: dict[str, list[SampleErrors]], out: Path, title: str,
             bootstrap: int = 1000, ci_seed: int = 0) -> Tabulated:
    """Tables I–III, the ratios to the strongest physics baseline and to CV, the paired comparisons, the
    lane-change tables (``lane_changes.md``) and the scene table (``scenes.md``) of one evaluated dataset,
    into ``out``."""
    tables = paper_tables(results, errors)
    write_tables(tables, out)
    ratios = ratio_to_cv(results)
    ratio_md = ratio_markdown(ratios, title)
    if ratios:
        write_json_atomic(out / "ratio_to_cv.json", ratios)
        write_text_atomic(out / "ratio_to_cv.md", ratio_md)
    baseline = ratio_to_baseline(results)
    baseline_md = baseline_markdown(baseline, title)
    if baseline["baseline"]:
        write_json_atomic(out / "ratio_to_baseline.json", baseline)
        write_text_atomic(out / "ratio_to_baseline.md", baseline_md)
    pairs_md = ""
    if bootstrap > 0:
        pairs = pairwise(results, errors, bootstrap, ci_seed)
        pairs_md = pairwise_markdown(pairs, 3) + "\n" + pairwise_markdown(pairs, 5)
        write_json_atomic(out / "pairs.json", pairs)
        write_text_atomic(out / "pairs.md", pairs_md)
    lane_md = "\n".join(part for part in (axes_markdown(results, title), phases_markdown(results, title),
                                           detection_markdown(results, title), conventions_markdown(results, title))
                         if part)
    write_text_atomic(out / "lane_changes.md", lane_md)
    scenes_md = scenes_markdown(results, title)
    write_text_atomic(out / "scenes.md", scenes_md)
    return Tabulated(tables, ratios, ratio_md, pairs_md, baseline if baseline["baseline"] else None, baseline_md,
                     lane_md, scenes_md)


def details_markdown(results: dict[str, dict], speed: dict[str, dict]) -> str:
    """Per-variant full metrics (overall) and training speed."""
    lines = ["| variant | seeds | n test | RMSE 1–5 s (m) | NLL 1–5 s (nats) | ADE | FDE | minADE | minFDE | "
             "lat acc | lon acc | train samples/s | epoch wall (s) | epochs | steps |",
             "|---|---|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for v, r in results.items():
        o = r["subsets"]["overall"]
        acc = r.get("maneuver_accuracy") or {}
        s = speed.get(v, {})
        seeds = ",".join(str(x) for x in r.get("seeds", [])) or DASH
        lines.append(f"| {v} | {seeds} | {o['n']} | {' '.join(fmt(x) for x in o['rmse'])} | "
                     f"{' '.join(fmt(x) for x in o['nll'])} | {fmt(o['ade'])} | {fmt(o['fde'])} | "
                     f"{fmt(o['min_ade'])} | {fmt(o['min_fde'])} | {fmt(acc.get('lat'))} | {fmt(acc.get('lon'))} | "
                     f"{fmt(s.get('train_samples_per_s'), 0)} | {fmt(s.get('epoch_train_s'), 1)} | "
                     f"{fmt(s.get('epochs'), 0)} | "
                     f"{fmt(s.get('steps'), 0)} |")
    return "\n".join(lines) + "\n"


def _training_records(result: dict[str, Any]) -> list[dict[str, Any]]:
    """The training record(s) of a result: one per seed (a combined result holds a list)."""
    training = result.get("training")
    records = training if isinstance(training, list) else [training]
    return [t for t in records if isinstance(t, dict)]


def readme_markdown(report: dict[str, Any], dataset: Dataset, main: Tabulated, history: Sequence[str]) -> str:
    """The benchmark folder's README: how the numbers were made, the tables, the full metrics."""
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
              f"{spec['recipe']}, overrides {' '.join(spec['overrides']) or '—'}.  ",
              f"Test split: every merge / left / right sample; keep samples every {spec['eval_stride']}-th frame, "
              "reweighted in *overall*. With several seeds a value is the mean over them; intervals: 95 %, from a "
              f"two-level bootstrap over training seeds and then vehicles ({spec['bootstrap']} resamples, seed "
              f"{spec['ci_seed']}; a deterministic physics baseline: vehicles only). Bold: better than every "
              "other column of its group by the same paired bootstrap (the interval of the difference excludes "
              f"zero); a class of fewer than {MIN_VEHICLES} vehicles is flagged and never bold; ties stay plain. "
              "Ratios are to the strongest physics baseline of the set and horizon, named beside them.", "",
              *(["Warnings:", "", *warnings, ""] if warnings else []),
              "Commands run into this folder (runs and evaluations are reused across them):", "",
              *[f"    {line}" for line in history], "",
              "RMSE in metres at exactly 1–5 s (Deo convention), Cartesian, point = mean of the most probable "
              "maneuver mode; Tables II–III use the variants with maneuver recognition. — = no samples / not run.", "",
              "Versions: " + ", ".join(f"{k} {v}" for k, v in report["machine"].items())
              + "; code " + json.dumps(report["versions"]), ""]
    body = [to_markdown(t) for t in main.tables]
    ratio = main.baseline_md + ("\n" + main.ratio_md if main.ratio_md else "") + \
        ("\n" + main.pairs_md if main.pairs_md else "")
    lanes = ("\n## Lane changes (across and along the road, by phase, detection)\n\n" + main.lane_md
             if main.lane_md else "")
    scenes = ("\n## Scenes (the futures of one frame's vehicles together)\n\n" + main.scenes_md
              if main.scenes_md else "")
    return "\n".join(header) + "\n" + "\n".join(body) + ("\n" + ratio if ratio else "") + lanes + scenes + \
        "\n## All variants (overall test set)\n\n" + details_markdown(report["results"], report["speed"])


def write_readme(out: Path, report: dict[str, Any], dataset: Dataset, main: Tabulated,
                 cross: dict[str, Tabulated], history: Sequence[str]) -> str:
    """The README (and its copy tables.md) of the benchmark folder ``out``, with a section per
    cross-scene set; returns its text."""
    text = readme_markdown(report, dataset, main, history)
    for name, tab in cross.items():
        text += f"\n## Cross-scene: {name} (not trained on; `cross/{name}/`)\n\n" + tab.baseline_md + "\n" + \
            tab.ratio_md + "\n" + "\n".join(to_markdown(t) for t in tab.tables) + \
            ("\n" + tab.lane_md if tab.lane_md else "") + ("\n" + tab.scenes_md if tab.scenes_md else "")
    write_text_atomic(out / "tables.md", text)
    write_text_atomic(out / "README.md", text)
    return text
