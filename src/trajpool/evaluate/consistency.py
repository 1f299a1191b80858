"""Collision-free joint modes: a marginal model's scene distribution conditioned on futures that fit together
(docs/reference.md §7, "Scene metrics").

A model that predicts each vehicle alone gives the scene the product of its marginals,
P(m_1, …, m_N) = Π_i P_i(m_i), under which two vehicles may be sent into the same spot at the same time.
Conditioning it on the event that no two vehicles' boxes overlap at any future step,

    P(m_1, …, m_N | no overlap) ∝ Π_i P_i(m_i) · Π_{i<j} 1[mode m_i of i and mode m_j of j never overlap],

is a pairwise Markov random field with hard constraints: a joint distribution over the scene that is not
the product of its marginals, made from any model of the paper without retraining (a planner's view: a
joint future that drives two cars into each other is not a future). Its most probable joint modes are
found by **resolving conflicts**: take a joint mode of the product; while some pairs overlap, group the
vehicles of the overlapping pairs into connected components and give each component (its other
vehicles fixed) the most probable combination of its vehicles' modes under which it overlaps neither
itself nor its fixed neighbours, searched best first (``k_best_joint_modes``) over at most
``MAX_COMBINATIONS`` combinations. The K joint modes are the resolved versions of the product's
``POOL`` × K most probable joint modes, without repeats, most probable first. The search is greedy
(component by component), so the result is a collision-free joint mode of high probability, not
provably the most probable one; a component with no collision-free combination within the budget keeps
its modes (``resolved`` False) and its overlap counts.

``mode_overlaps`` precomputes, for every pair of vehicles that can come near each other, the (M, M)
table of which pairs of their modes overlap, with the boxes of ``scenes.py`` (length × width behind the
front bumper, along the motion, separating-axis test); the search then needs no geometry.
"""

from __future__ import annotations

import math

import numpy as np

from trajpool.evaluate.scenes import boxes_overlap, k_best_joint_modes, step_headings, vehicle_boxes

MAX_COMBINATIONS = 729  # per component: every combination of three vehicles' nine modes
POOL = 3  # product joint modes resolved per joint mode kept
MAX_ROUNDS = 8  # resolution passes over the remaining conflicts

Overlaps = dict[tuple[int, int], np.ndarray]  # (i, j), i < j → (M, M) bool: mode a of i overlaps mode b of j


def mode_overlaps(front: np.ndarray, heading_t: np.ndarray, length: np.ndarray, width: np.ndarray) -> Overlaps:
    """For one scene's N vehicles with M modes of T future front positions ``front`` (N, M, T, 2) (absolute,
    m), heading at t (N,) and sizes (N,): {(i, j): (M, M) bool} for the pairs i < j with at least one
    overlapping pair of modes (at any step). Pairs whose swept boxes cannot meet are skipped unchecked."""
    front = np.asarray(front, dtype=np.float64)
    n, m = front.shape[:2]
    heading = step_headings(front, np.broadcast_to(np.asarray(heading_t, dtype=np.float64)[:, None], (n, m)))
    centre, axis, half = vehicle_boxes(front, heading, np.asarray(length, dtype=np.float64)[:, None, None],
                                       np.asarray(width, dtype=np.float64)[:, None, None])
    radius = np.hypot(half[..., 0], half[..., 1])  # (N, M, T)
    reach = radius.max((1, 2))[:, None]
    lo, hi = centre.min((1, 2)) - reach, centre.max((1, 2)) + reach  # (N, 2) the region each vehicle can touch
    out: Overlaps = {}
    first, second = np.triu_indices(n, 1)
    meet = ~((lo[first] > hi[second]).any(1) | (lo[second] > hi[first]).any(1))
    for i, j in zip(first[meet], second[meet]):
        close = (np.linalg.norm(centre[i][:, None] - centre[j][None], axis=-1)
                 < radius[i][:, None] + radius[j][None])  # (M, M, T)
        if not close.any():
            continue
        a, b, s = np.nonzero(close)
        hit = boxes_overlap(centre[i, a, s], axis[i, a, s], half[i, a, s], centre[j, b, s], axis[j, b, s],
                            half[j, b, s])
        table = np.zeros((m, m), dtype=bool)
        table[a[hit], b[hit]] = True
        if table.any():
            out[(int(i), int(j))] = table
    return out


def conflicts(assign: np.ndarray, overlaps: Overlaps) -> list[tuple[int, int]]:
    """The pairs (i, j) whose modes in ``assign`` (N,) overlap."""
    return [(i, j) for (i, j), table in overlaps.items() if table[assign[i], assign[j]]]


def _components(pairs: list[tuple[int, int]]) -> list[list[int]]:
    """Connected components of the graph of ``pairs``, each sorted, ordered by their smallest vehicle."""
    parent: dict[int, int] = {}

    def root(v: int) -> int:
        while parent.setdefault(v, v) != v:
            parent[v] = parent[parent[v]]
            v = parent[v]
        return v

    for i, j in pairs:
        parent[root(i)] = root(j)
    groups: dict[int, list[int]] = {}
    for v in sorted(parent):
        groups.setdefault(root(v), []).append(v)
    return sorted(groups.values(), key=lambda g: g[0])


def resolve(assign: np.ndarray, log_probs: np.ndarray, overlaps: Overlaps,
            max_combinations: int = MAX_COMBINATIONS) -> tuple[np.ndarray, bool]:
    """(a collision-free joint mode near ``assign`` (N,), whether it is collision-free): the module
    docstring's conflict resolution under per-vehicle mode log-probabilities ``log_probs`` (N, M)."""
    a = np.array(assign, dtype=np.int64)
    m = log_probs.shape[1]
    pairs_of: dict[int, list[tuple[int, int]]] = {}  # each vehicle's pairs that can overlap
    for pair in overlaps:
        pairs_of.setdefault(pair[0], []).append(pair)
        pairs_of.setdefault(pair[1], []).append(pair)
    for _ in range(MAX_ROUNDS):
        bad = conflicts(a, overlaps)
        if not bad:
            return a, True
        changed = False
        for comp in _components(bad):
            touching = list(dict.fromkeys(p for v in comp for p in pairs_of[v]))
            combos, _ = k_best_joint_modes(log_probs[comp], min(max_combinations, m ** len(comp)))
            for combo in combos:
                trial = a.copy()
                trial[comp] = combo
                if not any(overlaps[p][trial[p[0]], trial[p[1]]] for p in touching):
                    changed |= not np.array_equal(trial, a)
                    a = trial
                    break
        if not changed:
            break
    return a, not conflicts(a, overlaps)


def collision_free_joint_modes(log_probs: np.ndarray, overlaps: Overlaps, k: int,
                               pool: int = POOL) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(modes (K', N), joint log P under the product (K',), resolved (K',) bool) of the K' ≤ ``k`` most
    probable distinct resolved joint modes of the product's ``pool`` × ``k`` most probable ones."""
    lp = np.asarray(log_probs, dtype=np.float64)
    candidates, _ = k_best_joint_modes(lp, pool * k)
    rows = np.arange(lp.shape[0])
    seen: dict[tuple[int, ...], tuple[float, bool]] = {}
    for cand in candidates:
        a, ok = resolve(cand, lp, overlaps) if overlaps else (cand, True)
        key = tuple(int(v) for v in a)
        if key not in seen:
            seen[key] = (math.fsum(lp[rows, a]), ok)
    ranked = sorted(seen.items(), key=lambda kv: (-kv[1][0], kv[0]))[:k]
    modes = np.array([key for key, _ in ranked], dtype=np.int64).reshape(-1, lp.shape[0])
    return (modes, np.array([v[0] for _, v in ranked], dtype=np.float64),
            np.array([v[1] for _, v in ranked], dtype=bool))


def collision_free(kept: dict[str, np.ndarray], origin: np.ndarray, length: np.ndarray, width: np.ndarray,
                   k: int) -> np.ndarray:
    """``scenes.JointModes`` of the collision-free scene distribution: (K', N) joint modes of one scene from
    its ``scenes.collect`` arrays (every mode relative to its vehicle's position at t ``origin`` (N, 2))."""
    front = np.asarray(origin, dtype=np.float64)[:, None, None, :] + kept["modes"]
    overlaps = mode_overlaps(front, kept["heading"], length, width)
    return collision_free_joint_modes(kept["log_weights"], overlaps, k)[0]


JOINT_MODES = {"product": None, "collision_free": collision_free}  # scenes.JOINTS → its joint modes
