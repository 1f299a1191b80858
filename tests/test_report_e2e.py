"""The report on a real (tiny) pipeline: on-disk dataset → model checkpoint → evaluate → report with scenes."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from trajpool.data.tracks import COLUMNS, US101_LANE_ROLES, RecordingInfo, TrackTable

LANE = 3.66
CHROMIUM = Path("/usr/bin/chromium")


def highway_table(n_vehicles: int = 40, n_frames: int = 160, seed: int = 0) -> TrackTable:
    """Vehicles on lanes 1–3 and the on-ramp-like lane 7 (x beside lane 3), some changing lane left/right.

    A change moves x linearly between lane centres over 4 s; the lane id switches half-way.
    """
    rng = np.random.default_rng(seed)
    f = np.arange(n_frames)
    t = f / 10.0
    cols: dict[str, list] = {c: [] for c in COLUMNS}
    centre = {1: 0.5 * LANE, 2: 1.5 * LANE, 3: 2.5 * LANE, 7: 3.5 * LANE}
    for vid in range(1, n_vehicles + 1):
        lane = int(rng.choice([1, 2, 3, 7], p=[0.3, 0.3, 0.25, 0.15]))
        kind = rng.choice(["keep", "left", "right"], p=[0.5, 0.3, 0.2]) if lane != 7 else "left"
        target = {"keep": lane, "left": max(1, lane - 1) if lane != 7 else 3, "right": min(3, lane + 1)}[kind]
        t0 = rng.uniform(4.0, 9.0)
        frac = np.clip((t - t0) / 4.0, 0.0, 1.0)
        x = centre[lane] + frac * (centre[target] - centre[lane]) + rng.normal(0, 0.05, n_frames)
        lanes = np.where(frac < 0.5, lane, target)
        v0, acc = rng.uniform(12, 25), rng.choice([-0.8, 0.0, 0.6])
        v = np.clip(v0 + acc * np.clip(t - 5.0, 0, None), 2.0, None)
        y = 40.0 * rng.uniform(-1, 1) + 10.0 * vid % 120 + np.concatenate(([0.0], np.cumsum(v[1:] * 0.1)))
        for name, val in (("recording", np.zeros(n_frames)), ("vehicle", np.full(n_frames, vid)), ("frame", f),
                          ("x", x), ("y", y), ("speed", v), ("accel", np.gradient(v, 0.1)), ("lane", lanes),
                          ("length", np.full(n_frames, 4.5)), ("width", np.full(n_frames, 1.8)),
                          ("vclass", np.full(n_frames, 2))):
            cols[name].append(val)
    rec = RecordingInfo(name="toy-us101", source="<test>", location="us101", lane_roles=dict(US101_LANE_ROLES))
    return TrackTable.from_columns({k: np.concatenate(v) for k, v in cols.items()}, [rec]).sort()


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    from trajpool.data.dataset import open_dataset
    from trajpool.data.prepare import write_dataset
    from trajpool.evaluate.evaluate import evaluate_model
    from trajpool.models import create_model
    from trajpool.models.checkpoint import model_state
    from trajpool.train.checkpoint import save_checkpoint

    root = tmp_path_factory.mktemp("e2e")
    data = write_dataset(highway_table(), root / "data")
    dataset = open_dataset(data)
    bench = root / "bench"
    torch.manual_seed(0)
    for name in ("polar_vr", "cv"):
        model = create_model(name).eval()
        if model.trainable:
            model.set_normalization(torch.tensor([20.0, 1.5, 0.0]), torch.tensor([15.0, 0.5, 2.0]))
        run = bench / name
        run.mkdir(parents=True)
        fc = {"representation": model.representation, "neighbourhood": model.neighbourhood}
        save_checkpoint(run / "best.pt", {"model": model_state(model), "feature_config": fc})
        (run / "config.json").write_text(json.dumps({"data": str(data), "model": name}))
        (run / "evaluation.json").write_text(json.dumps(evaluate_model(model, dataset, "test")))
        (run / "metrics.jsonl").write_text(json.dumps({"event": "epoch", "epoch": 1, "step": 10, "train_loss": 3.0,
                                                       "val_loss": 2.5, "val_rmse": [1, 2, 3, 4, 5]}) + "\n")
    return root, data, dataset


def test_scene_samples_cover_the_test_classes(pipeline):
    from trajpool.report.samples import lane_markings, scene_samples

    root, data, dataset = pipeline
    marks = lane_markings(dataset)[0]
    assert marks == pytest.approx([0.0, LANE, 2 * LANE, 3 * LANE, 4 * LANE], abs=0.1)  # 4 lanes, 5 markings
    picked = scene_samples(root / "bench" / "polar_vr", data, max_samples=400)
    test = dataset.split_indices("test")
    present = {["keep", "merge", "left", "right"][c] for c in np.unique(np.asarray(dataset.labels["cls"])[test])}
    assert set(picked) == present and "keep" in present
    for name, pair in picked.items():
        assert pair["worst_error"] >= pair["chosen_error"] >= 0
        s = pair["worst"]
        assert ["keep", "merge", "left", "right"][s.cls] == name
        assert s.mean_xy.shape == (9, 25, 2) and s.probs.sum() == pytest.approx(1.0)
        assert s.lane_bounds is not None and min(s.lane_bounds) < 0 < max(s.lane_bounds)  # ego between markings
        keys = dataset.sample_keys(np.array([s.index]))  # named by where it is, not by its index
        assert (s.recording, s.vehicle, s.frame) == ("toy-us101", int(keys["vehicle"][0]), int(keys["frame"][0]))
        assert s.where == f"vehicle {s.vehicle} at frame {s.frame} (toy-us101)"


def test_report_with_scenes_from_the_run_config(pipeline, tmp_path):
    from trajpool.cli import main

    root, _, _ = pipeline
    out = tmp_path / "report"
    assert main(["report", str(root / "bench"), "--out", str(out), "--scene-samples", "400"]) == 0
    html = (out / "report.html").read_text()
    scenes = sorted(p.name for p in (out / "figures").glob("scene_*.png"))
    assert "scene_keep.png" in scenes
    assert html.count("data:image/png;base64,") == len(list((out / "figures").glob("*.png")))
    assert re.search(r"Polar-Vr \([^)]*polar_vr/best\.pt\) on the test split", html)
    if CHROMIUM.exists():
        from test_report import render_in_chromium

        dom, shot = render_in_chromium(out / "report.html", tmp_path)
        attrs = dict(re.findall(r'data-([a-z]+)="(-?\d+)"', re.search(r'id="render-check"[^>]*', dom).group(0)))
        assert int(attrs["rendered"]) == int(attrs["images"]) == len(list((out / "figures").glob("*.png")))


def test_a_single_run_is_evaluated_here_with_the_baselines(pipeline, tmp_path):
    """``trajpool report runs/X``: the run and the four physics baselines evaluated on its dataset's test
    split (the one its config names), with the same numbers as its own evaluation (deterministic), the
    summary against the strongest baseline, the paired comparisons and its scenes."""
    from trajpool.cli import main
    from trajpool.evaluate.tables import PHYSICS

    root, _, _ = pipeline
    run = root / "bench" / "polar_vr"
    out = tmp_path / "report"
    assert main(["report", str(run), "--out", str(out), "--scene-samples", "200"]) == 0
    html = (out / "report.html").read_text()
    evaluated = {p.stem for p in (out / "evaluations").glob("*.json")}
    assert evaluated == {"polar_vr", *PHYSICS}
    again = json.loads((out / "evaluations" / "polar_vr.json").read_text())
    saved = json.loads((run / "evaluation.json").read_text())
    assert again["subsets"]["overall"]["rmse"] == pytest.approx(saved["subsets"]["overall"]["rmse"])
    assert re.search(r"<title>Polar-Vr · data \(1 recording\)</title>", html)
    lead = re.search(r'<p class="lead">(.*?)</p>', html).group(1)
    assert lead.startswith("<b>Polar-Vr</b> — RMSE relative to the strongest physics baseline")  # one run: no "best"
    assert re.search(r"overall [\d.]+ \[[\d.]+, [\d.]+\] / [\d.]+ \[[\d.]+, [\d.]+\] × ", lead)  # ratios, intervals
    assert "Evaluated when this report was made" in html and "scene_keep.png" in html
    assert "minADE_K" in html and "MR@2 m" in html
    # without a dataset: what the folder holds, and how to see more
    lone = tmp_path / "lone"
    lone.mkdir()
    for name in ("best.pt", "metrics.jsonl"):
        (lone / name).write_bytes((run / name).read_bytes())
    html = (main(["report", str(lone), "--out", str(tmp_path / "r2"), "--no-scenes"]) == 0
            and (tmp_path / "r2" / "report.html").read_text())
    assert "pass --data DATASET" in html and "Training curves" in html
