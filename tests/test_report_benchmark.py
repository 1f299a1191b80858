"""The report of a benchmark-sized folder made by hand (no training): the title, the first line against
the strongest physics baseline, figures of at most six lines, intervals, the lateral/longitudinal split,
lane-change phases and detection when present, one named accuracy, and nothing shown twice."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from trajpool.benchmark.stats import ratio_to_baseline
from trajpool.evaluate.tables import FIVE, PHYSICS
from trajpool.report import figures as F
from trajpool.report import summary as S
from trajpool.report.naming import MAX_LINES, display, groups, main_models
from trajpool.report.sections import detection_table, lat_lon_table, phase_tables, rmse_table

# RMSE at 5 s per class (overall, keep, merge, left, right), as in docs/results.md
AT_5S = {"slstm": (4.23, 3.94, 9.52, 8.93, 10.01), "csp": (4.24, 3.96, 9.36, 8.90, 9.83),
         "sgan": (4.16, 3.88, 9.36, 8.86, 9.84), "polar": (4.75, 4.42, 9.64, 10.06, 12.19),
         "polar_vr": (3.92, 3.64, 8.77, 8.77, 9.48), "vlstm": (4.43, 4.14, 9.84, 9.26, 10.17),
         "cv": (6.33, 6.12, 10.30, 10.51, 12.30), "cv_raw": (5.77, 5.56, 9.69, 9.84, 11.34),
         "cv_speed": (5.20, 5.00, 9.90, 9.60, 11.00), "ca": (5.40, 5.10, 8.80, 10.20, 11.80)}
SAMPLES = {"overall": (41514, 443), "keep": (16928, 400), "merge": (8978, 165), "left": (1303, 21),
           "right": (10433, 173)}
SUBSETS = tuple(SAMPLES)


def _profile(v5: float, h: int) -> float:
    return round(v5 * (h / 5) ** 1.6, 4)


def result(name: str, at5: tuple[float, ...], maneuvers: bool, phases: bool = True) -> dict:
    """A ``results/<variant>.json`` object with every field the report reads."""
    subsets = {}
    for (subset, (n, vehicles)), v5 in zip(SAMPLES.items(), at5):
        rmse = [_profile(v5, h) for h in range(1, 6)]
        half = 0.05 + 0.02 * v5 * (30 / vehicles) ** 0.5
        subsets[subset] = {
            "n": n, "vehicles": vehicles, "n_split": n * (20 if subset in ("overall", "keep") else 1),
            "rmse": rmse, "rmse_ci": [[r - half * h / 5, r + half * h / 5] for h, r in enumerate(rmse, 1)],
            "rmse_std": [0.02 * h for h in range(1, 6)], "rmse_lat": [round(0.3 * r, 4) for r in rmse],
            "rmse_lon": [round((r * r - (0.3 * r) ** 2) ** 0.5, 4) for r in rmse],
            "nll": [0.5 * h for h in range(1, 6)], "ade": 0.4 * v5, "fde": 0.9 * v5,
            "min_ade": 0.3 * v5 if maneuvers else 0.4 * v5, "min_fde": 0.6 * v5 if maneuvers else 0.9 * v5,
            "metrics": {"miss_rate_2m": min(1.0, 0.08 * v5)}}
    out: dict = {"model": name.split("_nomaneuver")[0].split("_ens")[0], "horizon": "deo", "split": "test",
                 "stride": 50, "keep_weight": 50.07, "subsets": subsets, "maneuvers": maneuvers,
                 "maneuver_accuracy": None, "confusion": None, "maneuver_metrics": None}
    if maneuvers:
        out["maneuver_accuracy"] = {"lat": 0.976, "lon": 0.61}
        raw = [[16000, 500, 428], [2000, 3000, 175], [1500, 200, 8700]]
        out["confusion"] = {"lat": raw, "lon": [[9000, 3000, 3000], [2000, 8000, 1000], [2000, 1000, 9000]],
                            "rows": "true", "columns": "predicted",
                            "weighted": {"lat": [[16000 * 50, 500 * 50, 428 * 50], raw[1], raw[2]],
                                         "lon": [[300000, 100000, 100000], [100000, 300000, 50000],
                                                 [100000, 50000, 300000]]}}
        out["maneuver_metrics"] = {
            "lat": {"precision": {"keep": 0.98, "left": 0.6, "right": 0.8}, "recall": {"keep": 0.99, "left": 0.2,
                                                                                        "right": 0.25},
                    "auroc": {"keep": 0.93, "left": 0.94, "right": 0.91}, "ece": 0.004,
                    "detection": {"false_alarm_rate": 0.05, "recall": {"left": 0.81, "right": 0.77},
                                  "recall_ci": {"left": [0.7, 0.9], "right": [0.7, 0.84]},
                                  "lead_time_s": {"left": 2.4, "right": 2.1},
                                  "lead_time_ci": {"left": [2.1, 2.7], "right": [1.9, 2.3]}}},
            "lon": {"precision": {"constant": 0.8, "slowing": 0.7, "speeding": 0.7},
                    "recall": {"constant": 0.8, "slowing": 0.6, "speeding": 0.7},
                    "auroc": {"constant": 0.8, "slowing": 0.9, "speeding": 0.85}, "ece": 0.01}}
    if phases and name not in PHYSICS:
        phases = ("before_2s", "last_2s", "first_2s_after", "after_2s")
        out["phases"] = {cls: {ph: {"n": 300 + 10 * i, "vehicles": 20 + i,
                                    "rmse": [_profile(at5[2] * (1 + i / 10), h) for h in range(1, 6)],
                                    "rmse_lat": [0.5 * h for h in range(1, 6)],
                                    "rmse_lon": [1.5 * h for h in range(1, 6)]} for i, ph in enumerate(phases)}
                         for cls in ("merge", "left", "right")}
    return out


def _variants() -> dict[str, tuple[tuple[float, ...], bool]]:
    out = {}
    for name, at5 in AT_5S.items():
        trained = name not in PHYSICS
        out[name] = (at5, trained)
        if name in FIVE:
            out[f"{name}_nomaneuver"] = (tuple(v * 0.99 for v in at5), False)
        if trained:
            out[f"{name}_ens3"] = (tuple(v * 0.97 for v in at5), name in FIVE)
    return out


def pairs_for(results: dict[str, dict], best: str) -> list[dict]:
    """The pairs rows of ``best`` with every other variant at 3 s and 5 s; "small" below 30 vehicles,
    a tie where the difference is within 0.1 m."""
    rows = []
    for other in results:
        if other == best:
            continue
        for subset, (_, vehicles) in SAMPLES.items():
            for h in (3, 5):
                a = results[best]["subsets"][subset]["rmse"][h - 1]
                b = results[other]["subsets"][subset]["rmse"][h - 1]
                d, small = a - b, vehicles < 30
                lo, hi = d - 0.08, d + 0.08
                verdict = "tie" if small or lo <= 0 <= hi else ("a better" if hi < 0 else "b better")
                rows.append({"subset": subset, "horizon_s": h, "a": best, "b": other, "difference_m": d,
                             "ci": [lo, hi], "p": 0.001, "p_holm": 0.01, "verdict": verdict, "small": small,
                             "vehicles": vehicles, "seeds": [3, 1]})
    return rows


def rich_benchmark(root: Path, data: Path | None = None) -> Path:
    """A benchmark folder as ``trajpool benchmark --seeds 0,1,2 --ensemble`` writes it, by hand."""
    results = {name: result(name, at5, maneuvers) for name, (at5, maneuvers) in _variants().items()}
    (root / "results").mkdir(parents=True)
    for name, res in results.items():
        (root / "results" / f"{name}.json").write_text(json.dumps(res))
    (root / "ratio_to_baseline.json").write_text(json.dumps(ratio_to_baseline(results)))
    (root / "pairs.json").write_text(json.dumps(pairs_for(results, "polar_vr")))
    data_name = str(data) if data is not None else "nowhere/data-15minx4"
    (root / "benchmark.json").write_text(json.dumps({
        "command": "trajpool demo --benchmark", "spec": {"recipe": "trajpool", "data": data_name, "seeds": [0, 1, 2],
                                                         "epochs": 2, "max_steps": 2400, "stride": 25,
                                                         "eval_stride": 50, "bootstrap": 1000, "ci_seed": 0},
        "data": data_name, "seeds": [0, 1, 2], "started": "2026-12-24T08:00:00Z", "finished": "2026-12-24T09:40:00Z",
        "machine": {"torch": "2.13.0", "cpu_count": 2}}))
    for name, (_, _) in _variants().items():
        if name in PHYSICS or "_ens" in name:
            continue
        for seed in range(3):
            run = root / "runs" / name / f"seed{seed}"
            run.mkdir(parents=True)
            steps = [{"event": "step", "phase": "mse" if s <= 1000 else "nll", "step": s,
                      "loss": (3.0 / (1 + s / 200) + 0.1 * seed) if s <= 1000 else 0.5 - s / 4000}
                     for s in range(50, 2201, 50)]
            epochs = [{"event": "epoch", "phase": ph, "step": st, "epoch": e + 1, "train_loss": 1.0, "val_loss": v,
                       "val_rmse": [0.3, 0.9, 1.9, 3.1, AT_5S[name.split("_nomaneuver")[0]][0] + 0.1 * seed]}
                      for e, (ph, st, v) in enumerate((("mse", 1000, 1.6), ("nll", 2200, 0.2)))]
            (run / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in steps + epochs) + "\n")
    return root


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    return rich_benchmark(tmp_path_factory.mktemp("rich") / "bench-15minx4-s25e2m2400-trajpool-430f55a4-seeds3")


@pytest.fixture(scope="module")
def page(bench, tmp_path_factory):
    from trajpool.report.build import write_report

    out = tmp_path_factory.mktemp("rich-report")
    return write_report(bench, out, scenes=False).read_text(), out


def test_title_names_the_recipe_data_and_seeds(page):
    html, _ = page
    assert "<title>trajpool recipe · data-15minx4 · 3 seeds</title>" in html
    assert "bench-15minx4-s25e2m2400" not in re.search(r"<h1>.*?</h1>", html).group(0)
    assert S.title(None, {"train": {"model": "polar_vr", "seed": 0, "model_args": {"maneuvers": False}}}, 4,
                   "data/ds", "x") == "Polar-Vr w/o maneuvers · ds (4 recordings) · seed 0"


def test_the_first_line_names_the_best_against_the_strongest_baseline(bench, page):
    html, _ = page
    lead = re.search(r'<p class="lead">(.*?)</p>', html).group(1)
    assert lead.startswith("<b>Best of the five poolings with maneuver recognition: Polar-Vr</b>")
    # overall at 5 s: 3.92 / CV (speed at t) 5.20 = 0.75, its interval 1 + (d ± 0.08) / 5.20
    d = 3.92 - 5.20
    assert f"0.75 [{1 + (d - 0.08) / 5.2:.2f}, {1 + (d + 0.08) / 5.2:.2f}]" in lead
    assert "× CV (speed at t) at 3 / 5 s" in lead
    assert "left" in lead and "21 vehicles: too few to call a difference" in lead  # 21 < 30: flagged
    assert ("merge 1.00 [0.98, 1.02] / 1.00 [0.99, 1.01] × CA (Kalman) at 3 / 5 s "
            "(a tie with CA (Kalman) at 3 s and 5 s)") in lead  # 8.77 against 8.80 at 5 s, within the interval


def test_versus_reads_a_pair_written_either_way_round():
    pairs = [{"subset": "overall", "horizon_s": 5, "a": "cv", "b": "polar_vr", "difference_m": 1.0,
              "ci": [0.8, 1.2], "verdict": "a better"}]
    assert S.find_pair(pairs, "overall", 5, "polar_vr", "cv") == (-1.0, (-1.2, -0.8), "worse")
    assert S.find_pair(pairs, "overall", 3, "polar_vr", "cv") is None


def test_figures_hold_at_most_six_lines(bench, page):
    from trajpool.report.build import collect

    found = collect(bench, bench / "report", None, False, None)
    assert main_models(found.evals) == list(FIVE)
    for _, names in groups(found.evals):
        assert 0 < len(names) <= MAX_LINES
    lines = {s: main_models(found.evals) + [found.strongest[s][4]] for s in SUBSETS}
    fig = F.rmse_vs_horizon(found.evals, SUBSETS[1:], lines)
    assert all(len(ax.get_lines()) <= MAX_LINES for ax in fig.axes)
    assert len(fig.legends[0].get_texts()) <= MAX_LINES + 1  # per class a baseline: CV (speed at t) or CA
    bars = F.rmse_bars(found.evals, 5, SUBSETS, lines)
    ax = bars.axes[0]
    assert len(ax.patches) == len(SUBSETS) * MAX_LINES
    from matplotlib.container import ErrorbarContainer

    errorbars = [c for c in ax.containers if isinstance(c, ErrorbarContainer)]
    assert len(errorbars) == len(SUBSETS) * MAX_LINES  # every bar with its error bar
    ticks = [t.get_text() for t in ax.get_xticklabels()]
    assert "left: 1,303 samples\nof 21 vehicles\n⚠ fewer than 30 vehicles" in ticks
    html, out = page
    assert (out / "figures" / "rmse_horizon_group1.png").exists()
    assert html.count("<details") >= 4  # the other groups folded away


def test_colours_are_okabe_ito_and_baselines_dashed():
    style = F.looks(["polar_vr", "slstm", "cv", "cv_speed", "mystery"])
    assert style["polar_vr"].colour == "#0072B2" and style["cv"].ls != "-" and style["cv"].hatch
    assert style["cv"].ls != style["cv_speed"].ls
    assert style["mystery"].colour in F.OKABE_ITO and style["mystery"].colour not in ("#0072B2", "#E69F00")


def test_lateral_longitudinal_phases_and_detection_tables(bench):
    from trajpool.report.build import collect

    evals = collect(bench, bench / "report", None, False, None).evals
    header, rows = lat_lon_table(evals, "left")
    assert header[1:] == ["1 s", "2 s", "3 s", "4 s", "5 s"]
    pv = next(r for r in rows if r[0] == "Polar-Vr")
    assert pv[5] == "8.77 (2.63 / 8.37)"
    tables = phase_tables(evals, ["polar_vr", "cv_speed"])
    assert [cls for cls, _, _ in tables] == ["merge", "left", "right"]
    _, header, rows = tables[0]
    assert header[1] == "more than 2 s before the crossing (300 samples, 20 vehicles)"
    assert [r[0] for r in rows] == ["Polar-Vr"]  # the baseline has no phases
    head, rows, rate = detection_table(evals)
    assert rate == 0.05 and head[1] == "left: recall [95 %]"
    assert next(r for r in rows if r[0] == "Polar-Vr")[1:3] == ["0.81 [0.70, 0.90]", "2.40 [2.10, 2.70]"]
    # absent: no table, no error
    for ev in evals.values():
        ev.pop("phases", None)
        ((ev.get("maneuver_metrics") or {}).get("lat") or {}).pop("detection", None)
        for entry in ev["subsets"].values():
            entry.pop("rmse_lat")
    assert phase_tables(evals) == [] and detection_table(evals) is None and lat_lon_table(evals, "left") is None


def test_min_ade_k_and_the_miss_rate_are_shown(bench):
    from trajpool.report.build import collect

    evals = collect(bench, bench / "report", None, False, None).evals
    header, rows = rmse_table(evals, "overall", display)
    assert header[7:13] == ["ADE", "FDE", "minADE_K", "minFDE_K", "K", "MR@2 m"]
    k = header.index("K")
    by = {r[0]: r for r in rows}
    assert by["Polar-Vr"][k] == "9" and by["Polar-Vr w/o maneuvers"][k] == "1" and by["CV"][k] == "1"
    assert by["Polar-Vr"][header.index("MR@2 m")] == f"{0.08 * 3.92:.2f}"


def test_one_named_accuracy_and_nothing_twice(page):
    html, _ = page
    assert "images rendered" not in html and "<pre>" not in html
    assert "accuracy with the keep samples reweighted ×50.1, as in overall" in html
    assert html.count("<h2") == len(set(re.findall(r"<h2[^>]*>(.*?)</h2>", html)))


def test_screenshot_of_the_rich_report(page, tmp_path):
    from test_report import CHROMIUM, render_in_chromium

    if not CHROMIUM.exists():
        pytest.skip("needs Debian's chromium")
    html, out = page
    dom, shot = render_in_chromium(out / "report.html", tmp_path)
    attrs = dict(re.findall(r'data-([a-z]+)="(-?\d+)"', re.search(r'id="render-check"[^>]*', dom).group(0)))
    n_png = len(list((out / "figures").glob("*.png")))
    assert int(attrs["images"]) == int(attrs["rendered"]) == n_png  # folded-away figures decode too
    assert shot.stat().st_size > 50_000
