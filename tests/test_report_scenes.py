"""Whole-scene pictures: the overlap marks of a hand-built scene, which scenes a set shows, the report's
section on a tiny benchmark (and its absence where there is no scene), and ``trajpool plot --scene``."""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from matplotlib.colors import to_rgba

from trajpool.evaluate.scenes import SceneErrors, pair_overlaps
from trajpool.report.figures import new_figure
from trajpool.report.whole_scene import (
    OVERLAP_COLOUR,
    OVERLAP_GID,
    Overlap,
    WholeScene,
    draw_whole_scene,
    scene_title,
    strips,
    whole_scene_figure,
)

pytestmark = pytest.mark.usefixtures("one_thread")

LANE = 3.66
UP = math.pi / 2  # heading along +y (the road's direction)


def two_vehicles(stopped_ahead: bool = True) -> WholeScene:
    """Vehicle 7 in lane 1 at y = 0 predicted at 10 m/s (2 m a step); vehicle 9 standing in the same lane
    with its front at y = 40 (or, without ``stopped_ahead``, in the next lane). 7's front enters 9's box
    (y 35.5 … 40) at step 17 (front at 36 m, 3.6 s); the recorded futures slow down in time."""
    steps = np.arange(1, 26)
    x_b = 0.5 * LANE if stopped_ahead else 1.5 * LANE
    origin = np.array([[0.5 * LANE, 0.0], [x_b, 40.0]])
    pred = np.stack([np.stack((np.full(25, 0.5 * LANE), 2.0 * steps), -1), np.tile(origin[1], (25, 1))])
    fut = np.stack([np.stack((np.full(25, 0.5 * LANE), np.minimum(2.0 * steps, 30.0)), -1),
                    np.tile(origin[1], (25, 1))])
    hist = origin[:, None] + np.stack([np.stack((np.zeros(16), 2.0 * np.arange(-15, 1)), -1),
                                       np.zeros((16, 2))])
    return WholeScene(vehicle=np.array([7, 9]), origin=origin, hist=hist, fut=fut, pred=pred,
                      heading=np.array([UP, UP]), length=np.array([4.5, 4.5]), width=np.array([1.8, 1.8]),
                      recording="hand-built", frame=100, model="Model", sade=1.0, sfde=2.0,
                      lane_bounds=(0.0, LANE, 2 * LANE))


def overlap_patches(ax) -> list:
    return [p for p in ax.patches if p.get_gid() == OVERLAP_GID]


def test_overlapping_predicted_boxes_are_marked_at_their_first_step() -> None:
    scene = two_vehicles()
    assert scene.overlaps() == [Overlap(0, 1, 17)] and math.isclose(scene.overlaps()[0].time_s, 3.6)
    assert pair_overlaps(scene.pred, scene.heading, scene.length, scene.width)[2].tolist() == [True]  # the metric
    assert scene.overlaps(predicted=False) == []
    ax = new_figure(8, 3).subplots()
    assert draw_whole_scene(ax, scene) == [Overlap(0, 1, 17)]
    marked = overlap_patches(ax)
    assert len(marked) == 2
    assert all(p.get_edgecolor() == to_rgba(OVERLAP_COLOUR) and not p.get_fill() for p in marked)
    # plot axes are (y along, x across): 7's box behind its front at 36 m, 9's behind 40 m, both 1.8 m wide
    boxes = sorted((v[:, 0].min(), v[:, 0].max(), v[:, 1].min(), v[:, 1].max()) for v in
                   (p.get_xy()[:4] for p in marked))
    np.testing.assert_allclose(boxes, [(31.5, 36.0, 0.93, 2.73), (35.5, 40.0, 0.93, 2.73)], atol=1e-9)
    assert any(t.get_text() == "3.6 s" for t in ax.texts)
    title = scene_title([scene])
    assert "hand-built · frame 100 · 2 vehicles · recorded overlaps: 0" in title
    assert "Model: minSADE_1 1.00 m · minSFDE_1 2.00 m · predicted overlaps: 1 (vehicles 7 & 9 at 3.6 s)" in title
    fig = whole_scene_figure([scene])  # one strip: the marks drawn once
    assert sum(len(overlap_patches(a)) for a in fig.axes) == 2


def test_a_scene_without_overlaps_marks_none() -> None:
    scene = two_vehicles(stopped_ahead=False)
    ax = new_figure(8, 3).subplots()
    assert draw_whole_scene(ax, scene) == [] and not overlap_patches(ax)
    boxes = [c for c in ax.collections if c.get_gid() == "vehicle"]
    assert len(boxes) == 1 and len(boxes[0].get_paths()) == 2  # the boxes at t are drawn
    assert "predicted overlaps: 0" in scene_title([scene])


def test_a_long_road_is_cut_into_strips_at_one_scale() -> None:
    assert strips(0.0, 150.0) == [(0.0, 150.0)]
    pieces = strips(0.0, 600.0)
    assert len(pieces) == 3 and pieces[0][0] == 0.0 and pieces[-1][1] == 600.0
    scene = two_vehicles()
    far = WholeScene(**{**scene.__dict__, "origin": scene.origin + [0, 500], "hist": scene.hist + [0, 500],
                        "fut": scene.fut + [0, 500], "pred": scene.pred + [0, 500]})
    both = WholeScene(**{k: (np.concatenate((v, getattr(far, k))) if isinstance(v, np.ndarray) else v)
                         for k, v in scene.__dict__.items()})
    fig = whole_scene_figure([both, both])
    assert len(fig.axes) == 2 * len(strips(*both.extent()[:2]))  # per strip one panel per model
    assert {a.get_aspect() for a in fig.axes} == {1.0}
    assert sum(len(overlap_patches(a)) for a in fig.axes) >= 2 * 4  # both pairs, in both models' panels


def test_the_scenes_picked_per_set() -> None:
    from trajpool.report.scene_picks import pick_scenes

    def errors(overlap_pairs, overlap, sfde, vehicles):
        n = len(vehicles)
        return SceneErrors(np.zeros(n), np.arange(n) * 50, vehicles, [1, 9], np.ones((n, 2)),
                           np.stack((sfde, sfde), 1), np.ones(n), np.ones(n), overlap, overlap_pairs,
                           np.zeros(n, bool), np.zeros(n))

    e = errors([0, 2, 1, 0, 0], [False, True, True, False, False], [1.0, 5.0, 3.0, 2.0, 4.0], [3, 4, 5, 9, 2])
    assert pick_scenes(e) == [("overlaps", 1), ("typical", 2), ("dense", 3)]  # median of 1 … 5: 3.0
    quiet = errors([0, 0, 0], [False] * 3, [1.0, 2.0, 3.0], [2, 6, 3])
    assert pick_scenes(quiet) == [("typical, dense", 1)]  # no overlap anywhere: none picked for it


# --- the report ----------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def run(dataset: Path, tmp_path_factory) -> Path:
    from trajpool.models.config import ModelConfig
    from trajpool.train import TrainConfig, train

    cfg = TrainConfig(data=str(dataset), model="polar_vr", out=str(tmp_path_factory.mktemp("run") / "polar_vr"),
                      batch_size=64, stride=5, mse_epochs=0, nll_epochs=1, max_steps=3, norm_samples=256, threads=1,
                      model_args=ModelConfig(maneuvers=True, enc_dim=16, dec_dim=16))
    return Path(train(cfg))


def small_benchmark(root: Path, data: Path | None = None) -> Path:
    """A benchmark folder by hand with three variants (Polar-Vr, CV, CV (speed at t)): what the report
    reads, few figures."""
    from test_report_benchmark import AT_5S, result
    from trajpool.benchmark.stats import ratio_to_baseline

    results = {name: result(name, AT_5S[name], name == "polar_vr") for name in ("polar_vr", "cv", "cv_speed")}
    (root / "results").mkdir(parents=True)
    for name, res in results.items():
        (root / "results" / f"{name}.json").write_text(json.dumps(res))
    (root / "ratio_to_baseline.json").write_text(json.dumps(ratio_to_baseline(results)))
    (root / "benchmark.json").write_text(json.dumps({"data": str(data or "nowhere/ds"), "seeds": [0, 1],
                                                     "spec": {"recipe": "trajpool", "seeds": [0, 1]}}))
    return root


@pytest.fixture(scope="module")
def bench(dataset: Path, run: Path, tmp_path_factory) -> Path:
    """The small benchmark on the tiny dataset with a trained Polar-Vr as its seed 1 and the per-scene
    numbers its evaluation keeps."""
    from trajpool.benchmark.layout import result_paths
    from trajpool.benchmark.run import scene_errors_path
    from trajpool.data.dataset import open_dataset
    from trajpool.evaluate.evaluate import evaluate_scenes
    from trajpool.train.run import open_run

    root = small_benchmark(tmp_path_factory.mktemp("bench") / "bench", data=dataset)
    (root / "runs" / "polar_vr" / "seed1").mkdir(parents=True)
    shutil.copy(run / "best.pt", root / "runs" / "polar_vr" / "seed1" / "best.pt")
    opened = open_run(run)
    _, errors = evaluate_scenes(opened.model, open_dataset(dataset), feature_config=opened.features, bootstrap=0)
    path = scene_errors_path(result_paths(root / "results", "polar_vr", 1)[1])
    path.parent.mkdir(parents=True, exist_ok=True)
    errors.save(path)
    return root


def test_the_benchmark_report_has_whole_scenes(bench: Path, tmp_path: Path, monkeypatch) -> None:
    from trajpool.report import scene_picks
    from trajpool.report.build import write_report

    def never(*args, **kwargs):
        raise AssertionError("the benchmark kept its scenes' numbers: nothing to score here")

    monkeypatch.setattr(scene_picks, "score_scenes", never)
    html = write_report(bench, tmp_path / "report", evaluate=False).read_text()
    assert '<h2 id="whole-scenes">Whole scenes</h2>' in html
    assert "product of its marginals" in html and "CV (speed at t), the strongest physics baseline" in html
    pictures = sorted(p.name for p in (tmp_path / "report" / "figures").glob("whole_scene_*.png"))
    assert 2 <= len(pictures) <= 3 and "whole_scene_test_typical.png" in "".join(pictures)
    section = html[html.index('id="whole-scenes"'):]
    assert len(re.findall(r"<figure><img src=\"data:image/png;base64,", section)) == len(pictures)
    assert "test: the scene with the median minSFDE_1 (a typical one)" in section


def test_a_folder_without_scenes_renders_without_the_section(run: Path, small_dataset: Path, tmp_path: Path) -> None:
    from trajpool.report.build import write_report

    html = write_report(run, tmp_path / "small", data=small_dataset, evaluate=False).read_text()  # no scene there
    assert "Whole scenes" not in html and "<h2" in html
    assert not list((tmp_path / "small" / "figures").glob("whole_scene_*"))
    from trajpool.report.collect import collect
    from trajpool.report.html import Page
    from trajpool.report.scene_picks import add_whole_scenes

    results_only = small_benchmark(tmp_path / "bench", data=small_dataset)  # no checkpoint
    page = Page(title="x")
    add_whole_scenes(page, lambda *a: pytest.fail("no picture expected"), collect(results_only, tmp_path / "r2", None,
                                                                               False, None))
    assert page.parts == []


def test_each_cross_scene_set_is_drawn_from_its_own_dataset(dataset: Path, small_dataset: Path, tmp_path: Path) -> None:
    from test_report_benchmark import AT_5S, result
    from trajpool.benchmark.layout import recorded_paths
    from trajpool.report.collect import collect
    from trajpool.report.scene_picks import scene_sets

    root = small_benchmark(tmp_path / "bench", data=dataset)
    cross = root / "cross" / "unseen" / "results"
    cross.mkdir(parents=True)
    (cross / "cv.json").write_text(json.dumps({**result("cv", AT_5S["cv"], False), **{"paths": recorded_paths(
        root, small_dataset)}}))
    sets = scene_sets(collect(root, tmp_path / "report", None, False, None))
    assert [(name, Path(data).resolve() if data else None, folder) for name, data, folder in sets] == [
        ("test", dataset.resolve(), root / "results"), ("unseen", small_dataset.resolve(), cross)]


# --- trajpool plot --scene -------------------------------------------------------------------------------

def test_plot_draws_a_whole_scene(dataset: Path, run: Path, tmp_path: Path, capsys) -> None:
    from trajpool.cli import main as cli_main

    out = tmp_path / "scene.png"
    base = ["plot", "--data", str(dataset), "--frame", "100", "--scene"]
    assert cli_main([*base, "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    line = capsys.readouterr().out
    assert "test · synthetic · frame 100 · 6 vehicles" in line and "recorded tracks only" in line
    assert cli_main([*base, "--recording", "0", "--run", str(run), "--out", str(tmp_path / "run.png")]) == 0
    line = capsys.readouterr().out
    assert "Polar-Vr: minSADE_1 " in line and "predicted overlaps:" in line and (tmp_path / "run.png").stat().st_size


def test_plot_scene_says_where_the_scenes_are(dataset: Path, tmp_path: Path, capsys) -> None:
    from trajpool.cli import main as cli_main

    out = tmp_path / "x.png"
    assert cli_main(["plot", "--data", str(dataset), "--frame", "120", "--scene", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no scene at frame 120" in err and "t ≡ 0 mod 50" in err
    assert "the scenes lie at frames 50, 100, 150, 200" in err
    assert cli_main(["plot", "--data", str(dataset), "--frame", "100", "--scene", "--vehicle", "3",
                     "--out", str(out)]) == 2
    assert "leave --vehicle out" in capsys.readouterr().err
    assert cli_main(["plot", "--data", str(dataset), "--frame", "100", "--out", str(out)]) == 2
    assert "give the vehicle: --vehicle V (or --scene" in capsys.readouterr().err
    assert not out.exists()
