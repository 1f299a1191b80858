"""The report: figures from evaluation JSON / metrics.jsonl, the HTML page, and a real headless browser."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

from trajpool.models.prediction import Prediction
from trajpool.report import curves as C
from trajpool.report import figures as F
from trajpool.report.build import discover, markdown_tables, rmse_table, write_report
from trajpool.report.html import table_html
from trajpool.report.scene import SceneSample, ellipse_params, final_errors, pick_samples, scene_figure

CHROMIUM = Path("/usr/bin/chromium")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def evaluation(model: str, scale: float, maneuvers: bool = True, merge_n: int = 7) -> dict:
    def entry(n: int, k: float) -> dict:
        if n == 0:
            return {"n": 0, "rmse": [None] * 5, "nll": [None] * 5, "ade": None, "fde": None,
                    "min_ade": None, "min_fde": None}
        return {"n": n, "rmse": [round(k * scale * h, 3) for h in (0.5, 1.2, 2.0, 3.1, 4.4)],
                "nll": [0.5 * h for h in range(1, 6)], "ade": 1.5 * k * scale, "fde": 4.0 * k * scale,
                "min_ade": 1.0, "min_fde": 2.0}

    out = {"model": model, "horizon": "deo",
           "subsets": {"overall": entry(100, 1.0), "keep": entry(80, 0.9), "merge": entry(merge_n, 1.4),
                       "left": entry(8, 1.3), "right": entry(5, 1.2)},
           "maneuver_accuracy": None, "confusion": None}
    if maneuvers:
        out["maneuver_accuracy"] = {"lat": 0.9, "lon": 0.7}
        out["confusion"] = {"lat": [[80, 3, 2], [2, 6, 0], [1, 0, 6]], "lon": [[50, 5, 5], [6, 14, 0], [4, 0, 16]],
                            "rows": "true", "columns": "predicted"}
        out["maneuver_metrics"] = {
            "lat": {"precision": {"keep": 0.96, "left": 0.67, "right": 0.75},
                    "recall": {"keep": 0.94, "left": 0.75, "right": 0.86},
                    "auroc": {"keep": 0.91, "left": 0.88, "right": None}, "ece": 0.042},
            "lon": {"precision": {"constant": 0.83, "slowing": 0.74, "speeding": 0.76},
                    "recall": {"constant": 0.83, "slowing": 0.7, "speeding": 0.8},
                    "auroc": {"constant": 0.8, "slowing": 0.9, "speeding": 0.85}, "ece": 0.1}}
    return out


def fake_benchmark(root: Path) -> Path:
    """A benchmark-like folder: two runs with evaluation + metrics, one cv evaluation, a table file."""
    for name, scale in (("csp", 1.0), ("polar_vr", 0.8)):
        run = root / name
        run.mkdir(parents=True)
        (run / "evaluation.json").write_text(json.dumps(evaluation(name, scale)))
        lines = [{"kind": "step", "step": s, "epoch": 0, "train_loss": 5.0 / (1 + s)} for s in range(0, 100, 10)]
        lines += [{"kind": "epoch", "step": 50 * (e + 1), "epoch": e, "val_loss": 3.0 - e, "val_rmse": 2.0 - 0.3 * e}
                  for e in range(3)]
        (run / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in lines) + "\n")
    cv = root / "cv"
    cv.mkdir()
    (cv / "evaluation.json").write_text(json.dumps(evaluation("cv", 1.5, maneuvers=False, merge_n=0)))
    (root / "table_2.md").write_text("| method | 1 s | 5 s |\n|---|---|---|\n| csp | 0.5 | **4.4** |\n"
                                     "| cv | 0.7 | 6.6 |\n")
    return root


def test_rmse_table_bold_only_for_separated_intervals_and_empty_subset():
    evals = {"a": evaluation("a", 1.0), "b": evaluation("b", 0.5, merge_n=0)}
    header, rows = rmse_table(evals, "overall")
    assert header[:3] == ["model", "n", "1 s"]
    # no intervals in these evaluations: a lower number alone is not bold
    assert rows[1][6] == f"{0.5 * 4.4:.2f}" and rows[0][6] == f"{4.4:.2f}"
    _, merge_rows = rmse_table(evals, "merge")
    assert merge_rows[1][1] == "0" and merge_rows[1][2] == "—"  # empty subset: a dash, not a zero
    assert merge_rows[0][2] == f"{1.4 * 0.5:.2f}"  # a single value is not "best" of anything
    # with intervals: b's [2.0, 2.4] lies below a's [4.0, 4.8] at 5 s → bold; at 1 s they overlap → plain
    for ev, lo5, hi5 in ((evals["a"], 4.0, 4.8), (evals["b"], 2.0, 2.4)):
        ev["subsets"]["overall"]["rmse_ci"] = [[0.0, 1.0]] * 4 + [[lo5, hi5]]
    _, rows = rmse_table(evals, "overall")
    assert rows[1][6] == f"**{0.5 * 4.4:.2f}** ± 0.20" and rows[0][6] == f"{4.4:.2f} ± 0.40"
    assert rows[1][2] == f"{0.5 * 0.5:.2f} ± 0.50" and not rows[0][2].startswith("**")
    evals["a"]["subsets"]["overall"]["rmse_ci"] = None  # one model without an interval: nothing tested
    _, rows = rmse_table(evals, "overall")
    assert not rows[1][6].startswith("**")


def test_subset_stats_and_confusion_lookup():
    ev = evaluation("m", 1.0, merge_n=0)
    n, rmse = F.subset_stats(ev, "merge")
    assert n == 0 and np.isnan(rmse).all()
    n, rmse = F.subset_stats(ev, "keep")
    assert n == 80 and rmse[2] == pytest.approx(0.9 * 2.0)
    mats = F.confusion_matrices(ev)
    assert set(mats) == {"lat", "lon"} and mats["lat"][0, 0] == 80
    assert F.confusion_matrices(evaluation("cv", 1.0, maneuvers=False)) == {}


def test_figures_are_pngs():
    evals = {"a": evaluation("a", 1.0), "b": evaluation("b", 0.7, merge_n=0)}
    for fig in (F.rmse_vs_horizon(evals), F.rmse_bars(evals, 3), F.rmse_bars(evals, 5),
                F.confusion_figure("a", F.confusion_matrices(evals["a"])),
                C.training_curves({"a": [{"step": 1, "train_loss": 2.0},
                                         {"step": 2, "val_loss": 1.0, "val_rmse": 3.0}]})):
        png = F.figure_png(fig)
        assert png.startswith(PNG_MAGIC) and len(png) > 5000


def test_many_series_get_distinct_colours_and_a_legend_in_columns():
    """A benchmark with its ensembles has 24 bars a group: 24 different colours, the legend in 2 columns."""
    from matplotlib.colors import to_hex

    for n in (5, 15, 24, 60):
        assert len({to_hex(F.colour(j, n)) for j in range(n)}) == n
    ratios = {"in distribution": {f"m{j}": 0.5 + j / 100 for j in range(24)}, "other": {"m0": 0.9}}
    fig = F.ratio_bars(ratios, 5)
    assert fig.legends[0]._ncols == 2 and len(fig.legends[0].get_texts()) == 24


def test_metric_keys_prefers_known_names():
    losses, rmses = C.metric_keys([{"step": 1, "train_loss": 1.0, "lr": 1e-3}, {"val_loss": 2.0, "val_rmse": 1.0,
                                                                               "val_rmse_5s": 4.0}])
    assert losses == ["train_loss", "val_loss"] and rmses[0] == "val_rmse"
    x, y, xkey = C._series([{"step": 3, "val_rmse": [1.0, 2.0, None, 4.0, 5.5]}, {"step": 4, "loss": 1.0}], "val_rmse")
    assert list(x) == [3.0] and list(y) == [5.5] and xkey == "step"  # per-horizon list: the 5 s value


def test_ellipse_params_axes_swapped():
    # variance 4 along x (lateral, plot vertical), 1 along y (plot horizontal): 1σ ellipse 2 wide, 4 high
    w, h, angle = ellipse_params(np.array([[4.0, 0.0], [0.0, 1.0]]), 1.0)
    assert (w, h) == pytest.approx((4.0, 2.0)) and abs(abs(angle) - 90) < 1e-6  # major axis vertical
    w, h, angle = ellipse_params(np.array([[1.0, 0.0], [0.0, 9.0]]), 2.0)
    assert (w, h) == pytest.approx((12.0, 4.0)) and abs(angle) % 180 < 1e-6


class _B:
    """A minimal stand-in with the Batch fields the scene code reads."""

    def __init__(self, n: int = 6, k: int = 3):
        g = torch.Generator().manual_seed(0)
        t = torch.linspace(-3, 0, 16)
        self.hist_xy = torch.stack((torch.zeros(n, 16), 20 * t.expand(n, 16)), -1)
        s = torch.linspace(0.2, 5, 25)
        self.fut_xy = torch.stack((torch.zeros(n, 25), 20 * s.expand(n, 25)), -1)
        self.fut_mask = torch.ones(n, 25, dtype=torch.bool)
        self.fut_mask[1, 10:] = False
        self.nbr_xy = torch.randn(n, k, 16, 2, generator=g) + torch.tensor([3.66, 10.0])
        self.nbr_mask = torch.tensor([[True, False, True]] * n)
        self.cls = torch.tensor([0, 0, 1, 2, 3, 3])
        self.lat = torch.tensor([0, 0, 1, 1, 2, 2])
        self.lon = torch.zeros(n, dtype=torch.long)
        self.index = torch.arange(n) + 100


def _prediction(batch: _B, offsets: torch.Tensor) -> Prediction:
    n = len(batch.index)
    mean = batch.fut_xy[:, None].repeat(1, 9, 1, 1) + offsets.view(n, 1, 1, 1) * torch.tensor([0.0, 1.0])
    mean[:, 1, :, 0] -= 3.66
    tril = torch.diag_embed(torch.full((n, 9, 25, 2), 0.5) * torch.linspace(1, 3, 25).view(1, 1, 25, 1))
    logw = torch.log_softmax(torch.tensor([3.0, 2.0] + [0.0] * 7).expand(n, 9), -1)
    return Prediction("cartesian", mean, tril, logw)


def test_final_errors_and_pick_samples():
    b = _B()
    pred = _prediction(b, torch.tensor([0.0, 1.0, 2.0, 3.0, 4.0, 5.0]))
    err = final_errors(pred, b)
    assert err == pytest.approx([0, 1, 2, 3, 4, 5])  # constant offset: error is the offset (mode 0 best)
    picked = pick_samples(err, b.cls.numpy())
    assert picked["keep"] == {"chosen": 1, "worst": 1} and picked["right"] == {"chosen": 5, "worst": 5}
    assert picked["merge"]["worst"] == 2 and "left" in picked


def test_scene_figure_from_batch_and_prediction():
    b = _B()
    pred = _prediction(b, torch.zeros(6))
    s = SceneSample.from_batch(b, pred, 1)
    assert s.nbr_xy.shape == (2, 16, 2) and s.fut_mask.sum() == 10
    assert s.probs.sum() == pytest.approx(1.0) and s.probs.argmax() == 0
    png = F.figure_png(scene_figure([s, SceneSample.from_batch(b, pred, 4)]))
    assert png.startswith(PNG_MAGIC)
    keyed = SceneSample.from_batch(b, pred, 1, key=("us101-sim-s7", 1234, 5678))
    fig = scene_figure([keyed])
    ax = fig.axes[0]
    assert ax.get_aspect() == 1.0  # a metre as long across the road as along it: ellipses undistorted
    assert ax.get_title(loc="left") == "keep · vehicle 1234 at frame 5678 (us101-sim-s7) · true keep/constant"
    assert ax.get_legend() is not None and fig.legends  # the modes beside the panel, the rest below


def test_markdown_tables_and_html_escaping():
    found = markdown_tables("text\n| a | b |\n|---|:-:|\n| 1 | **2** |\n\nmore")
    assert found == [(["a", "b"], [["1", "**2**"]])]
    html = table_html(["x<y"], [["**1.00**"], ["<b>"]])
    assert "x&lt;y" in html and "<b>1.00</b>" in html and "&lt;b&gt;" in html


def test_discover_and_write_report(tmp_path):
    root = fake_benchmark(tmp_path / "bench")
    runs, tables = discover(root)
    labels = {r.label for r in runs}
    assert labels == {"csp", "polar_vr", "cv"} and [t.name for t in tables] == ["table_2.md"]
    (tmp_path / "rep" / "figures").mkdir(parents=True)
    (tmp_path / "rep" / "figures" / "confusion_csp.png").write_bytes(PNG_MAGIC)  # an earlier report's
    html_path = write_report(root, tmp_path / "rep", scenes=False)
    html = html_path.read_text()
    pngs = sorted(p.name for p in (tmp_path / "rep" / "figures").glob("*.png"))
    assert {"rmse_horizon_overall.png", "rmse_horizon_classes.png", "rmse_bars_3s.png", "rmse_bars_5s.png",
            "rmse_horizon_group1.png", "rmse_bars_5s_group1.png",  # the physics baselines, folded away
            "training_curves.png", "confusion.png"} == set(pngs)
    assert html.count("data:image/png;base64,") == len(pngs)
    assert not re.search(r"""(src|href)=["'](https?:|//)""", html)  # nothing external
    assert html.count("<table") >= 1 + 5 + 1 + 1  # against CV, five subsets, accuracy, per-class metrics
    assert "table_2" not in html and "<pre>" not in html  # the Markdown copy of the same numbers: not again
    assert html.index("confusion matrices (rows true") < html.index("precision / recall / AUROC")
    lead = re.search(r'<p class="lead">(.*?)</p>', html).group(1)
    assert lead.startswith("<b>Best of the five poolings with maneuver recognition: Polar-Vr</b>")
    assert "× CV at 3 / 5 s" in lead  # the only physics baseline, no pairs: no interval, no verdict


def test_discover_joins_benchmark_results_to_runs(tmp_path):
    """trajpool benchmark's layout: runs/<variant>/ (metrics, checkpoint) and results/<variant>.json."""
    root = tmp_path / "bench"
    for name in ("csp", "polar_vr"):
        (root / "runs" / name).mkdir(parents=True)
        (root / "runs" / name / "metrics.jsonl").write_text('{"step": 1, "loss": 2.0}\n')
    (root / "results").mkdir()
    for name in ("csp", "polar_vr", "cv"):
        (root / "results" / f"{name}.json").write_text(json.dumps(evaluation(name, 1.0)))
    (root / "table1.md").write_text("**Table I.** caption\n\n| h | a |\n|---|---:|\n| 1 | **0.5** |\n")
    (root / "tables.md").write_text("| h | a |\n|---|---:|\n| 1 | 0.5 |\n")
    (root / "README.md").write_text("| not | a table of results |\n|---|---|\n")
    runs, tables = discover(root)
    by_label = {r.label: r for r in runs}
    assert set(by_label) == {"csp", "polar_vr", "cv"}
    assert by_label["csp"].metrics and by_label["csp"].evaluation["model"] == "csp"
    assert by_label["cv"].evaluation["model"] == "cv" and not by_label["cv"].metrics
    assert [t.name for t in tables] == ["table1.md"]


def test_maneuver_metric_rows_and_older_results(tmp_path):
    from trajpool.report.sections import MANEUVER_METRICS_HEADER, maneuver_metric_rows

    rows = maneuver_metric_rows(evaluation("csp", 1.0))
    assert len(rows) == 6 and all(len(r) == len(MANEUVER_METRICS_HEADER) for r in rows)
    assert rows[0] == ["lateral", "keep", "0.96", "0.94", "0.91", "0.042"]
    assert rows[2] == ["", "right", "0.75", "0.86", "—", ""]  # a null AUROC is a dash, ECE once per head
    assert rows[3][:2] == ["longitudinal", "constant"] and rows[3][-1] == "0.100"
    assert maneuver_metric_rows(evaluation("cv", 1.0, maneuvers=False)) == []
    assert maneuver_metric_rows({"maneuver_metrics": {"lat": {"recall": {"keep": "x"}, "ece": [1]}}}) == \
        [["lateral", "keep", "—", "—", "—", "—"]]  # malformed: dashes, no crash
    # an older evaluation JSON (no maneuver_metrics) still gives its confusion figure, without the table
    root = fake_benchmark(tmp_path / "bench")
    old = json.loads((root / "csp" / "evaluation.json").read_text())
    del old["maneuver_metrics"]
    (root / "csp" / "evaluation.json").write_text(json.dumps(old))
    html = write_report(root, tmp_path / "rep", scenes=False).read_text()
    assert (tmp_path / "rep" / "figures" / "confusion.png").exists()
    table = re.search(r"<th>head</th><th>class</th>(.*?)</tr>", html).group(1)
    assert table == "<th>Polar-Vr</th>"  # polar_vr only
    assert "AUROC" in html


def test_report_rejects_empty_folder(tmp_path):
    from trajpool.errors import InputError

    with pytest.raises(InputError, match="found no evaluation"):
        write_report(tmp_path, tmp_path / "out", scenes=False)
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "metrics.jsonl").write_text('{"step": 1}\nnot json\n')
    with pytest.raises(InputError, match=r"line 2"):
        discover(tmp_path)


def render_in_chromium(html_path: Path, tmp_path: Path) -> tuple[str, Path]:
    """(dumped DOM after load, screenshot path) from Debian's headless chromium."""
    common = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
              "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-extensions",
              f"--user-data-dir={tmp_path / 'chrome-profile'}", "--virtual-time-budget=5000"]
    url = html_path.resolve().as_uri()
    dom = subprocess.run(common + ["--dump-dom", url], capture_output=True, text=True, timeout=120)
    assert dom.returncode == 0, dom.stderr[-2000:]
    shot = tmp_path / "screenshot.png"
    res = subprocess.run(common + [f"--screenshot={shot}", "--window-size=1280,2000", url],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    return dom.stdout, shot


@pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium (apt-get install chromium)")
def test_report_renders_in_headless_chromium(tmp_path):
    root = fake_benchmark(tmp_path / "bench")
    html_path = write_report(root, tmp_path / "rep", scenes=False)
    dom, shot = render_in_chromium(html_path, tmp_path)
    check = re.search(r'id="render-check"[^>]*', dom)
    assert check, dom[:500]
    attrs = dict(re.findall(r'data-([a-z]+)="(-?\d+)"', check.group(0)))
    n_png = len(list((tmp_path / "rep" / "figures").glob("*.png")))
    assert int(attrs["images"]) == n_png and int(attrs["rendered"]) == n_png  # every image decoded
    assert int(attrs["tables"]) >= 7
    assert "RMSE against horizon" in dom and "Best of the five poolings" in dom
    assert "images rendered" not in dom  # the check is for tests, not for the reader
    assert shot.read_bytes().startswith(PNG_MAGIC) and shot.stat().st_size > 10_000
    shutil.copy(shot, tmp_path / "keep.png")


def test_generalisation_side_by_side(tmp_path):
    """A benchmark folder with results/ and cross/<set>/results/: per model the RMSE at 5 s on every set
    and its ratio to the strongest physics baseline, here CV (hand-computed from the fake evaluations: the
    RMSEs scale with ``scale``)."""
    from trajpool.report.build import generalisation_table

    root = tmp_path / "bench"
    for folder, scales in ((root / "results", {"csp": 1.0, "polar_vr": 0.8, "cv": 1.25}),
                           (root / "cross" / "heavy" / "results", {"csp": 2.2, "polar_vr": 1.6, "cv": 2.0})):
        folder.mkdir(parents=True)
        for model, scale in scales.items():
            (folder / f"{model}.json").write_text(json.dumps(evaluation(model, scale, maneuvers=model != "cv")))
    (root / "results" / "per_seed").mkdir()  # ignored, as the .npz files would be
    header, rows, ratios = generalisation_table(root)
    assert header[0] == "model" and header[1].startswith("in distribution") and header[3].startswith("heavy")
    by_model = {r[0]: r for r in rows}
    assert by_model["CSP"][1] == "4.40" and by_model["CSP"][2] == "0.80 / 0.80"  # ÷ CV, the only baseline
    assert by_model["CSP"][4] == "1.10 / 1.10"  # 2.2 / 2.0: worse than CV off the training scenes
    assert ratios["heavy"]["polar_vr"] == pytest.approx(0.8) and ratios["in distribution"]["cv"] == 1.0
    assert generalisation_table(tmp_path / "nothing") is None
    html = write_report(root, tmp_path / "rep", scenes=False).read_text()
    assert "off the training scenes" in html
    assert (tmp_path / "rep" / "figures" / "generalisation_ratio_5s.png").exists()
