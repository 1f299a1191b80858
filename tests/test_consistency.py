"""Collision-free joint modes (``evaluate/consistency.py``): the mode-pair overlap tables against the scene
metrics' own pair test, conflict resolution by hand, against brute force where the search is exact,
invariance, and ``evaluate --scenes --joint collision_free``."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from trajpool.cli import main as cli_main
from trajpool.evaluate.consistency import (
    collision_free,
    collision_free_joint_modes,
    conflicts,
    mode_overlaps,
    resolve,
)
from trajpool.evaluate.scenes import k_best_joint_modes, pair_overlaps, scene_numbers

pytestmark = pytest.mark.usefixtures("one_thread")

STEPS = np.arange(1, 26)[:, None] * 0.2  # s


def _straight(speeds: list[float], lane_x: float = 0.0) -> np.ndarray:
    """(M, 25, 2) futures relative to the position at t: straight along +y at each speed (m/s)."""
    return np.stack([np.concatenate((np.full((25, 1), lane_x), STEPS * v), 1) for v in speeds])


def _follower_and_leader(p_fast: float = 0.6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two vehicles in one lane, the follower 10 m behind: the follower's modes 30 / 20 m/s (fast first,
    probability ``p_fast``), the leader's 20 / 21 m/s (0.9 / 0.1). Fast follower: it reaches the leader."""
    origin = np.array([[0.0, 0.0], [0.0, 10.0]])
    modes = np.stack((_straight([30.0, 20.0]), _straight([20.0, 21.0])))  # (2, 2, 25, 2)
    log_probs = np.log(np.array([[p_fast, 1 - p_fast], [0.9, 0.1]]))
    return origin, modes, log_probs


def test_the_follower_that_would_drive_into_its_leader_brakes() -> None:
    origin, modes, lp = _follower_and_leader()
    overlaps = mode_overlaps(origin[:, None, None] + modes, np.full(2, math.pi / 2), np.full(2, 4.5), np.full(2, 1.8))
    # by hand: the fast follower covers 10 m more than a 20 m/s leader in 1 s, 4.5 m boxes meet after ~0.55 s
    # (and it gains 9 m per second on the 21 m/s one); at 20 m/s it never gains
    assert list(overlaps) == [(0, 1)]
    assert overlaps[(0, 1)].tolist() == [[True, True], [False, False]]
    product, _ = k_best_joint_modes(lp, 1)
    assert product[0].tolist() == [0, 0] and conflicts(product[0], overlaps) == [(0, 1)]
    modes_cf, logp, ok = collision_free_joint_modes(lp, overlaps, k=4)
    assert modes_cf.tolist() == [[1, 0], [1, 1]] and ok.all()  # the follower at the leader's speed, first
    assert logp == pytest.approx([math.log(0.4 * 0.9), math.log(0.4 * 0.1)])


def test_mode_tables_agree_with_the_pair_test_of_the_scene_metrics() -> None:
    rng = np.random.default_rng(3)
    n, m = 4, 3
    origin = np.stack((np.array([0.0, 3.6, 0.0, 3.6]) + rng.normal(0, 0.3, n), np.array([0.0, 4.0, 12.0, 18.0])), -1)
    modes = np.stack([np.stack([np.concatenate((STEPS * rng.normal(0, 0.6), STEPS * rng.uniform(14, 30)), 1)
                                for _ in range(m)]) for _ in range(n)])
    heading, length, width = np.full(n, math.pi / 2), rng.uniform(4, 5, n), rng.uniform(1.7, 2.0, n)
    front = origin[:, None, None] + modes
    tables = mode_overlaps(front, heading, length, width)
    seen = 0
    for i, j in itertools.combinations(range(n), 2):
        for a, b in itertools.product(range(m), repeat=2):
            _, _, hit = pair_overlaps(np.stack((front[i, a], front[j, b])), heading[[i, j]], length[[i, j]],
                                      width[[i, j]])
            assert bool(hit[0]) == bool(tables.get((i, j), np.zeros((m, m), bool))[a, b]), (i, j, a, b)
            seen += bool(hit[0])
    assert 0 < seen < len(list(itertools.combinations(range(n), 2))) * m * m  # some pairs overlap, not all


def test_one_conflict_is_resolved_as_brute_force_does() -> None:
    """A single conflicting component whose other vehicles have no conflict: the search enumerates the
    component's combinations, so its answer is the most probable collision-free joint mode."""
    rng = np.random.default_rng(11)
    for _ in range(30):
        n, m = 4, 3
        lp = np.log(rng.dirichlet(np.ones(m), size=n))
        top = lp.argmax(1)
        table = rng.random((m, m)) < 0.5
        table[top[0], top[1]] = True  # the product's most probable joint mode conflicts
        overlaps = {(0, 1): table}
        free = [c for c in itertools.product(range(m), repeat=n) if not table[c[0], c[1]]]
        if not free:
            continue
        best = max(free, key=lambda c: sum(lp[i, c[i]] for i in range(n)))
        got, ok = resolve(top, lp, overlaps)
        assert ok and tuple(got) == best


def test_without_conflicts_the_joint_modes_are_the_product() -> None:
    rng = np.random.default_rng(5)
    lp = np.log(rng.dirichlet(np.ones(9), size=6))
    modes, logp, ok = collision_free_joint_modes(lp, {}, k=9)
    product, product_lp = k_best_joint_modes(lp, 9)
    assert modes.tolist() == product.tolist() and logp == pytest.approx(product_lp) and ok.all()


def test_a_conflict_without_a_way_out_keeps_its_modes_and_says_so() -> None:
    lp = np.log(np.array([[0.7, 0.3], [0.6, 0.4]]))
    overlaps = {(0, 1): np.ones((2, 2), bool)}
    got, ok = resolve(np.array([0, 0]), lp, overlaps)
    assert got.tolist() == [0, 0] and not ok
    modes, _, resolved = collision_free_joint_modes(lp, overlaps, k=1)
    assert modes.tolist() == [[0, 0]] and not resolved[0]


def _scene(rng: np.random.Generator, n: int = 6, m: int = 9) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """A dense one-lane-pair scene with modes of several speeds, whose most probable futures overlap."""
    origin = np.stack((np.tile([1.8, 5.5], n)[:n], np.arange(n) * 8.0), -1)
    speeds = rng.uniform(15, 30, (n, m))
    modes = np.stack([_straight(list(s)) for s in speeds])
    fut = _straight([20.0])[0][None].repeat(n, 0)
    err = np.linalg.norm(modes - fut[:, None], axis=-1)
    log_weights = np.log(rng.dirichlet(np.ones(m), size=n))
    kept = {"log_weights": log_weights, "ade": err.mean(-1), "fde": err[..., -1], "fut": fut, "modes": modes,
            "point": modes[np.arange(n), log_weights.argmax(1)], "heading": np.full(n, math.pi / 2)}
    return kept, origin


def test_collision_free_scene_numbers_are_invariant_and_overlap_less() -> None:
    rng = np.random.default_rng(8)
    length, width = np.full(6, 4.5), np.full(6, 1.8)
    product_hits = free_hits = 0
    for _ in range(10):
        kept, origin = _scene(rng)
        base = scene_numbers(kept, origin, length, width, 5.49, 27.432, joint_modes=collision_free)
        product = scene_numbers(kept, origin, length, width, 5.49, 27.432)
        product_hits += product["overlap_pairs"]
        free_hits += base["overlap_pairs"]
        assert base["sade"][0] >= product["sade"][0] - 1e-9 or base["overlap_pairs"] < product["overlap_pairs"]
        order = rng.permutation(6)
        permuted = scene_numbers({k: v[order] for k, v in kept.items()}, origin[order], length, width, 5.49, 27.432,
                                 joint_modes=collision_free)
        moved = scene_numbers(kept, origin + np.array([-512.3, 3021.7]), length, width, 5.49, 27.432,
                              joint_modes=collision_free)
        for other in (permuted, moved):
            for key, value in base.items():
                assert np.allclose(other[key], value, atol=1e-9), key
    assert product_hits > 0 and free_hits < product_hits


def test_evaluate_scenes_with_collision_free_joint_modes(dataset: Path, capsys) -> None:
    args = ["evaluate", "cv", "--data", str(dataset), "--scenes", "--json", "--bootstrap", "50"]
    assert cli_main(args) == 0
    product = json.loads(capsys.readouterr().out)["scenes"]
    assert cli_main(args + ["--joint", "collision_free"]) == 0
    free = json.loads(capsys.readouterr().out)["scenes"]
    assert product["joint_name"] == "product" and free["joint_name"] == "collision_free"
    assert "conditioned on no two vehicles' futures overlapping" in free["joint"]
    assert free["minSADE"] == product["minSADE"]  # one mode per vehicle: nothing to choose
    assert cli_main(["evaluate", "cv", "--data", str(dataset), "--joint", "collision_free"]) == 2
    assert "give --scenes" in capsys.readouterr().err
