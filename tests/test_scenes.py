"""Scene metrics (``evaluate/scenes.py``): k-best joint modes against brute force, minSADE / minSFDE by hand,
box overlaps by hand, recorded futures of a simulated scene, invariance, the scene bootstrap, the CLI and
the benchmark's scene table."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from train_data import make_dataset
from trajpool.cli import main as cli_main
from trajpool.evaluate.scenes import (
    RATES,
    NoScenes,
    SceneErrors,
    boxes_overlap,
    collect,
    k_best_joint_modes,
    min_scene_displacements,
    scene_groups,
    scene_numbers,
    scene_summary,
    step_headings,
    vehicle_boxes,
)
from trajpool.models.prediction import Prediction

pytestmark = pytest.mark.usefixtures("one_thread")


# --- k-best joint modes ------------------------------------------------------------------------------

def brute_force(log_probs: np.ndarray) -> list[tuple[float, tuple[int, ...]]]:
    """Every combination of modes with its joint log-probability, most probable first."""
    n, m = log_probs.shape
    combos = [(math.fsum(log_probs[i, c] for i, c in enumerate(combo)), combo)
              for combo in itertools.product(range(m), repeat=n)]
    return sorted(combos, key=lambda x: -x[0])


def check_k_best(log_probs: np.ndarray, k: int) -> None:
    modes, joint = k_best_joint_modes(log_probs, k)
    every = brute_force(log_probs)
    want = min(k, len(every))
    assert modes.shape == (want, log_probs.shape[0]) and joint.shape == (want,)
    assert len({tuple(row) for row in modes.tolist()}) == want  # distinct combinations
    assert joint.tolist() == pytest.approx([v for v, _ in every[:want]], abs=1e-12)  # the top values, in order
    for row, value in zip(modes, joint):  # each stated value is its combination's
        assert value == pytest.approx(math.fsum(log_probs[i, c] for i, c in enumerate(row)), abs=1e-12)
    threshold = every[want - 1][0]  # with ties at the boundary any of the tied ones may be taken
    assert all(math.fsum(log_probs[i, c] for i, c in enumerate(row)) >= threshold - 1e-12 for row in modes)


def test_k_best_joint_modes_match_brute_force() -> None:
    rng = np.random.default_rng(0)
    log_probs = np.log(rng.dirichlet(np.ones(9), size=3))  # N = 3 vehicles, 9 modes: 729 combinations
    for k in (1, 2, 9, 100, 729, 1000):
        check_k_best(log_probs, k)
    modes, _ = k_best_joint_modes(log_probs, 729)  # no ties: the full order is brute force's
    assert [tuple(r) for r in modes.tolist()] == [c for _, c in brute_force(log_probs)]
    assert k_best_joint_modes(log_probs, 1)[0].tolist() == [log_probs.argmax(1).tolist()]


def test_k_best_joint_modes_with_ties_and_few_combinations() -> None:
    tied = np.log(np.array([[0.5, 0.25, 0.25], [0.25, 0.25, 0.5], [0.4, 0.4, 0.2]]))
    for k in (1, 3, 5, 9, 27, 40):
        check_k_best(tied, k)
    nine = np.log(np.full((3, 9), 1 / 9))  # everything ties: 729 equal combinations
    check_k_best(nine, 9)
    modes, joint = k_best_joint_modes(np.zeros((4, 1)), 9)  # one mode each (CV): one joint mode
    assert modes.tolist() == [[0, 0, 0, 0]] and joint.tolist() == [0.0]
    modes, _ = k_best_joint_modes(np.log([[0.7, 0.3], [0.6, 0.4]]), 9)  # 4 combinations < K
    assert modes.tolist() == [[0, 0], [0, 1], [1, 0], [1, 1]]  # P .42, .28, .18, .12
    with pytest.raises(ValueError):
        k_best_joint_modes(np.zeros((2, 3)), 0)


# --- minSADE / minSFDE -------------------------------------------------------------------------------

def _prediction(offsets_5s: list[list[float]], probs: list[list[float]]) -> tuple[Prediction, SimpleNamespace]:
    """Vehicles driving straight along +y at 10 m/s; mode m of vehicle i is offset sideways by a distance
    that grows linearly to ``offsets_5s[i][m]`` at 5 s (so ADE = 13/25 of FDE)."""
    n, m = len(probs), len(probs[0])
    steps = torch.arange(1, 26, dtype=torch.float64)
    fut = torch.stack((torch.zeros(25, dtype=torch.float64), 2.0 * steps), -1).expand(n, 25, 2).clone()
    offset = torch.tensor(offsets_5s, dtype=torch.float64)[:, :, None] * steps / 25  # (N, M, 25)
    mean = fut[:, None].expand(n, m, 25, 2).clone()
    mean[..., 0] += offset
    pred = Prediction("cartesian", mean.float(), torch.eye(2).expand(n, m, 25, 2, 2).clone(),
                      torch.log(torch.tensor(probs)))
    batch = SimpleNamespace(fut_xy=fut.float(), fut_mask=torch.ones(n, 25, dtype=torch.bool),
                            ego_heading=torch.full((n,), math.pi / 2))
    return pred, batch


def test_min_scene_displacements_by_hand() -> None:
    # joint probabilities: (0,0) .30, (0,1) .24, (1,0) .15, (1,1) .12, (0,2) .06, (2,0) .05, …
    pred, batch = _prediction([[4.0, 1.0, 0.0], [2.0, 6.0, 0.0]], [[0.6, 0.3, 0.1], [0.5, 0.4, 0.1]])
    kept = collect(pred, batch)
    assert np.allclose(kept["fde"], [[4, 1, 0], [2, 6, 0]], atol=1e-5)
    sade, sfde = min_scene_displacements(kept["log_weights"], kept["ade"], kept["fde"], (1, 3, 9))
    # K = 1: (4 + 2) / 2; K = 3 adds (0,1): (4 + 6) / 2 and (1,0): (1 + 2) / 2; K = 9: (2,2) is 0
    assert sfde.tolist() == pytest.approx([3.0, 1.5, 0.0], abs=1e-5)
    assert sade.tolist() == pytest.approx([3.0 * 13 / 25, 1.5 * 13 / 25, 0.0], abs=1e-5)


def test_min_sade_and_sfde_are_minimised_separately() -> None:
    # vehicle 0's mode 1 is far at the end but close on average, mode 0 the reverse; vehicle 1 is exact
    kept = {"log_weights": np.log([[0.6, 0.4], [1.0, 1e-9]]), "ade": np.array([[3.0, 1.0], [0.0, 0.0]]),
            "fde": np.array([[2.0, 8.0], [0.0, 0.0]])}
    sade, sfde = min_scene_displacements(kept["log_weights"], kept["ade"], kept["fde"], (1, 9))
    assert sade.tolist() == [1.5, 0.5] and sfde.tolist() == [1.0, 1.0]


# --- boxes and overlaps ------------------------------------------------------------------------------

def _overlap(front_a, heading_a, front_b, heading_b, length=4.0, width=2.0) -> bool:
    a = vehicle_boxes(np.array(front_a, float), np.array(heading_a), length, width)
    b = vehicle_boxes(np.array(front_b, float), np.array(heading_b), length, width)
    return bool(boxes_overlap(*a, *b))


def test_boxes_touch_overlap_and_miss() -> None:
    up = math.pi / 2  # along +y: the box of a front bumper at (0, 0) covers x ∈ [−1, 1], y ∈ [−4, 0]
    assert not _overlap((0, 0), up, (0, 4), up)  # nose to tail: touching is not overlapping
    assert _overlap((0, 0), up, (0, 3.9), up)
    assert not _overlap((0, 0), up, (0, 4.1), up)
    assert not _overlap((0, 0), up, (2, 0), up)  # side by side, touching
    assert _overlap((0, 0), up, (1.9, -1), up)
    assert _overlap((0, 0), up, (0, -2), -up)  # head-on, interlocked
    assert _overlap((0, 0), 0.0, (0.5, 0), 0.0, length=2, width=1)  # half a length apart along the road
    # 45°: a unit square (2 × 2) at the origin and one rotated by 45°, whose corner reaches √2 from its centre
    quarter = math.pi / 4
    tilted = lambda c: (c[0] + math.cos(quarter), c[1] + math.sin(quarter))  # noqa: E731 - front of a 2 × 2 box
    assert _overlap((1, 0), 0.0, tilted((1 + math.sqrt(2) - 0.01, 0)), quarter, length=2, width=2)
    assert not _overlap((1, 0), 0.0, tilted((1 + math.sqrt(2) + 0.01, 0)), quarter, length=2, width=2)
    # their axis-aligned bounds overlap, the boxes do not (only the diagonal axis separates them) …
    assert not _overlap((1, 0), 0.0, tilted((2, 2)), quarter, length=2, width=2)
    assert _overlap((1, 0), 0.0, tilted((1.6, 1.6)), quarter, length=2, width=2)  # … until they do


def test_step_headings_follow_the_motion_and_hold_when_standing() -> None:
    path = np.array([[0, 1], [0, 2], [1, 3], [1, 3.05], [1, 3.05]], float)  # up, diagonal, then standing
    theta = step_headings(path, np.array(math.pi / 2 - 0.1))
    assert theta.tolist() == pytest.approx([math.pi / 2 - 0.1, math.pi / 2, math.pi / 4, math.pi / 4, math.pi / 4])


def test_recorded_futures_of_a_simulated_scene_never_overlap(tmp_path: Path) -> None:
    """SUMO's cars keep their gaps: the recorded futures give no overlap, a check of the boxes (front
    bumper, length behind it, along the motion) and of the reader's sizes. (The training fixture's
    synthetic vehicles drive through each other, so its recorded futures do overlap; in a 5-minute
    simulation 2 of 794 neighbouring test pairs do: a motorcycle sharing a lane with a car (SUMO's
    sub-lanes) that crawls sideways, so that its direction of motion, 105–150°, is not its body's.)"""
    pytest.importorskip("sumo")
    from trajpool.data.dataset import Dataset
    from trajpool.data.readers import read_tracks
    from trajpool.evaluate.evaluate import evaluate_scenes
    from trajpool.models import create_model
    from trajpool.sim.simulate import simulate

    sim = simulate("us101", tmp_path / "sim", minutes=0.5, seed=3, warmup=30.0)
    ds = Dataset.from_tracks(read_tracks([sim.path]))
    res, errors = evaluate_scenes(create_model("cv"), ds, "train", stride=10, bootstrap=0)
    assert res["n_scenes"] >= 10 and res["vehicles_per_scene"]["mean"] > 10 and res["neighbour_pairs"] > 100
    assert res["overlap_rate"]["recorded_scenes"] == 0.0 and res["overlap_rate"]["recorded_pairs"] == 0.0
    assert not errors.recorded_overlap.any()


# --- invariance --------------------------------------------------------------------------------------

def _random_scene(rng: np.random.Generator, n: int = 5, m: int = 9) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """A dense random scene (two lanes, 6 m apart along the road) whose futures do overlap."""
    steps = np.arange(1, 26)[:, None]
    origin = np.stack((np.tile([1.8, 5.5], n)[:n] + rng.normal(0, 0.2, n), np.arange(n) * 6.0), -1)
    fut = np.stack((rng.normal(0, 0.05, (n, 25)), steps.T * rng.uniform(1.5, 3.0, (n, 1))), -1)
    modes = fut[:, None] + rng.normal(0, 1.0, (n, m, 1, 2)) * steps / 10
    ade = np.linalg.norm(modes - fut[:, None], axis=-1).mean(-1)
    fde = np.linalg.norm(modes - fut[:, None], axis=-1)[..., -1]
    log_weights = np.log(rng.dirichlet(np.ones(m), size=n))
    kept = {"log_weights": log_weights, "ade": ade, "fde": fde, "fut": fut,
            "point": modes[np.arange(n), log_weights.argmax(1)], "heading": np.full(n, math.pi / 2)}
    return kept, origin


def test_scene_numbers_do_not_depend_on_order_or_place() -> None:
    rng = np.random.default_rng(4)
    hits = 0
    for _ in range(20):
        kept, origin = _random_scene(rng)
        length, width = np.full(5, 4.5), np.full(5, 1.8)
        base = scene_numbers(kept, origin, length, width, 5.49, 27.432)
        hits += base["overlap_pairs"]
        order = rng.permutation(5)
        permuted = scene_numbers({k: v[order] for k, v in kept.items()}, origin[order], length, width, 5.49, 27.432)
        moved = scene_numbers(kept, origin + np.array([-812.3, 4021.7]), length, width, 5.49, 27.432)
        for other in (permuted, moved):
            assert other.keys() == base.keys()
            for key, value in base.items():
                assert np.allclose(other[key], value, atol=1e-9), key
    assert hits > 0  # the scenes had overlaps to keep


def test_scenes_are_frames_of_the_split_with_the_full_future(dataset: Path) -> None:
    from trajpool.data.dataset import open_dataset

    ds = open_dataset(dataset)
    groups = scene_groups(ds, "test", 50)
    assert len(groups) >= 2 and (groups.sizes >= 2).all() and (groups.frame % 50 == 0).all()
    keys = ds.sample_keys(groups.index)
    assert (np.asarray(ds.samples["split"])[groups.index] == 2).all()
    assert (np.asarray(ds.samples["fut_frames"])[groups.index] >= 50).all()
    for a, b, frame in zip(groups.start[:-1], groups.start[1:], groups.frame):
        assert (keys["frame"][a:b] == frame).all() and (np.diff(keys["vehicle"][a:b]) > 0).all()
    assert len(scene_groups(ds, "test", 299)) == 0


# --- the scene bootstrap -----------------------------------------------------------------------------

def _scene_errors(rng: np.random.Generator, scenes: int, shift: float = 0.0) -> SceneErrors:
    vehicles = rng.integers(2, 8, scenes)
    pairs = vehicles * (vehicles - 1) // 2
    neighbours = rng.binomial(pairs, 0.3)
    sade = rng.gamma(4.0, 0.5, (scenes, 1)) + shift
    return SceneErrors(np.zeros(scenes), np.arange(scenes) * 50, vehicles, [1, 9], np.hstack((sade, sade * 0.8)),
                       np.hstack((sade * 2, sade * 1.6)), pairs, neighbours, rng.random(scenes) < 0.3,
                       rng.binomial(neighbours, 0.1), np.zeros(scenes, bool), np.zeros(scenes), modes=9,
                       d_lat=5.49, d_lon=27.432)


def test_scene_interval_covers_the_value_and_narrows_with_more_scenes(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    few, many = _scene_errors(rng, 20), _scene_errors(rng, 400)
    widths = []
    for errors in (few, many):
        res = scene_summary(errors, 500, 0)
        assert res["n_scenes"] == len(errors) and res["K"] == [1, 9]
        assert res["minSADE"]["1"] == pytest.approx(errors.sade[:, 0].mean())
        assert res["overlap_rate"]["pairs"] == pytest.approx(errors.overlap_pairs.sum() / errors.neighbour_pairs.sum())
        for key, values in (("minSADE", res["minSADE"]), ("minSFDE", res["minSFDE"])):
            for k, v in values.items():
                lo, hi = res[f"{key}_ci"][k]
                assert lo <= v <= hi
        for name in ("scenes", "pairs"):
            lo, hi = res["overlap_rate_ci"][name]
            assert lo <= res["overlap_rate"][name] <= hi
        assert res["overlap_rate"]["recorded_scenes"] == 0.0 and res["overlap_rate_ci"]["recorded_pairs"] == [0, 0]
        widths.append(res["minSADE_ci"]["1"][1] - res["minSADE_ci"]["1"][0])
    assert widths[1] < widths[0] / 2  # 20× the scenes: about √20 narrower
    assert SceneErrors.load(many.save(tmp_path / "s.scenes.npz")).same_scenes(many)
    assert scene_summary(SceneErrors.load(tmp_path / "s.scenes.npz"), 500, 0) == scene_summary(many, 500, 0)


def test_two_seeds_are_resampled_at_two_levels() -> None:
    one = _scene_errors(np.random.default_rng(2), 200)
    other = _scene_errors(np.random.default_rng(2), 200, shift=1.0)  # the same scenes, 1 m worse
    alone = scene_summary(one, 500, 0)
    both = scene_summary([one, other], 500, 0)
    assert both["bootstrap"]["levels"] == ["training seeds", "scenes"] and both["seeds"] == 2
    assert both["minSADE"]["1"] == pytest.approx(alone["minSADE"]["1"] + 0.5)  # the mean over the seeds
    lo, hi = both["minSADE_ci"]["1"]
    assert lo < alone["minSADE"]["1"] + 0.2 and hi > alone["minSADE"]["1"] + 0.8  # spans the seeds' spread
    assert hi - lo > 2 * (alone["minSADE_ci"]["1"][1] - alone["minSADE_ci"]["1"][0])
    with pytest.raises(ValueError, match="same scenes"):
        scene_summary([one, _scene_errors(np.random.default_rng(2), 100)], 100, 0)
    assert scene_summary(one, 0, 0)["minSADE_ci"] == {"1": None, "9": None}  # no resamples: no interval


# --- the command line and the benchmark --------------------------------------------------------------

def _strict(text: str) -> dict:
    def refuse(name: str) -> None:
        raise AssertionError(f"{name} in the JSON")

    return json.loads(text, parse_constant=refuse)


def test_evaluate_scenes_on_the_command_line(dataset: Path, capsys) -> None:
    for model in ("cv", "ca"):
        assert cli_main(["evaluate", model, "--data", str(dataset), "--scenes", "--json", "--bootstrap", "100"]) == 0
        res = _strict(capsys.readouterr().out)
        scenes = res["scenes"]
        assert scenes["stride"] == 50 and scenes["n_scenes"] >= 2 and scenes["K"] == [1, 9]
        assert scenes["vehicles_per_scene"]["mean"] >= 2 and scenes["vehicles_per_scene"]["max"] >= 2
        for key in ("minSADE", "minSFDE"):
            assert set(scenes[key]) == set(scenes[f"{key}_ci"]) == {"1", "9"}
            assert scenes[key]["9"] == scenes[key]["1"] > 0  # one mode: one joint mode
        assert set(scenes["overlap_rate"]) == set(scenes["overlap_rate_ci"]) == set(RATES)
        assert res["subsets"]["overall"]["n"] > 0  # and the rest of the result as before
    assert cli_main(["evaluate", "cv", "--data", str(dataset), "--json", "--bootstrap", "0"]) == 0
    assert "scenes" not in _strict(capsys.readouterr().out)  # without --scenes: unchanged
    assert cli_main(["evaluate", "cv", "--data", str(dataset), "--scenes", "--bootstrap", "0"]) == 0
    text = capsys.readouterr().out
    assert "scenes: " in text and "minSADE_9" in text and "recorded futures" in text
    assert cli_main(["evaluate", "cv", "--data", str(dataset), "--scenes", "--scene-stride", "299", "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "has no scene" in captured.err and "--scene-stride" in captured.err
    assert issubclass(NoScenes, Exception)


def test_benchmark_writes_the_scene_table(tmp_path: Path, capsys) -> None:
    data = make_dataset(tmp_path / "ds")
    out = tmp_path / "bench"
    args = ["benchmark", "--data", str(data), "--out", str(out), "--models", "slstm,cv", "--seeds", "0,1",
            "--epochs", "1", "--max-steps", "2", "--stride", "5", "--eval-stride", "4", "--threads", "1",
            "--bootstrap", "50", "batch_size=32", "model_args.enc_dim=16", "model_args.dec_dim=16"]
    assert cli_main(args) == 0
    table = (out / "scenes.md").read_text()
    assert "| slstm |" in table and "| cv |" in table and "minSADE_9" in table and "Recorded futures" in table
    assert "## Scenes" in (out / "README.md").read_text()
    slstm = json.loads((out / "results" / "slstm.json").read_text())["scenes"]
    assert slstm["bootstrap"]["levels"] == ["training seeds", "scenes"] and slstm["modes"] == 9
    per_seed = [json.loads((out / "results" / "per_seed" / "slstm" / f"seed{s}.json").read_text())["scenes"]
                for s in (0, 1)]
    assert slstm["minSADE"]["9"] == pytest.approx((per_seed[0]["minSADE"]["9"] + per_seed[1]["minSADE"]["9"]) / 2)
    assert slstm["minSADE"]["9"] <= slstm["minSADE"]["1"]
    assert (out / "results" / "per_seed" / "slstm" / "seed0.scenes.npz").exists()
    assert (out / "results" / "cv.scenes.npz").exists()
    mtime = (out / "results" / "cv.json").stat().st_mtime
    capsys.readouterr()
    assert cli_main(args) == 0  # the evaluations and their scenes are reused
    assert (out / "results" / "cv.json").stat().st_mtime == mtime
