"""Which whole scenes the report draws (``report.whole_scene``), and the few predictions they need.

Per evaluated set (a benchmark's test split and each cross-scene set, or a run's test split): the scene
with the most predicted overlaps (neighbouring pairs, then any pair; none when no scene has one), a
typical one (the median minSFDE_1) and the densest (most vehicles), two or three distinct frames. They
are chosen from the per-scene numbers the benchmark kept (``<variant>.scenes.npz`` of the drawn seed);
where there are none (a single run, an older folder) the model scores an even spread of at most
``max_samples`` of the scenes' samples here. Then only the chosen scenes' samples are predicted, by the
best pooling with maneuver recognition (the report's first line, ``summary.best_model``) and beside it the
strongest physics baseline (overall, 5 s) on the same frames, each fed as it is evaluated (the run's own
``FeatureConfig``; the dataset's lane map and lane markings, as the report's other scenes).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from trajpool.benchmark.layout import result_paths, results_folders
from trajpool.data.batch import BatchAssembler
from trajpool.data.dataset import open_dataset
from trajpool.errors import InputError, TrajpoolError
from trajpool.evaluate.evaluate import predictions
from trajpool.evaluate.scenes import (
    JOINT_K,
    SceneErrors,
    SceneGroups,
    collect,
    join_batches,
    require_scenes,
    scene_errors,
    scene_groups,
    scene_numbers,
    vehicle_sizes,
)
from trajpool.features import FeatureConfig, feature_config_for
from trajpool.report import summary as S
from trajpool.report.collect import Collected, dataset_from_config, is_evaluation, load_json
from trajpool.report.figures import looks
from trajpool.report.html import Page
from trajpool.report.naming import display, is_physics
from trajpool.report.samples import lane_markings
from trajpool.report.whole_scene import WholeScene, whole_scene_figure

log = logging.getLogger(__name__)

KINDS = {"overlaps": "the most predicted overlaps", "typical": "the median minSFDE_1 (a typical one)",
         "dense": "the most vehicles"}
BASELINE_COLOURS = ("#E69F00", "#009E73", "#CC79A7")  # a baseline's future: never black, the recorded one's
CAPTION = ("One frame t of a recording with every vehicle of its scene (the test split's vehicles there with the "
           "full 5 s of recorded future, as the scene metrics define it, docs/reference.md §7), to scale: y along the "
           "road, x across it, one metre the same length both ways (a long road cut into strips). Each vehicle: its "
           "3 s of history (grey), its recorded 5 s future (black), the model's most likely future (dashed: the most "
           "probable joint mode, K = 1, each vehicle's most probable mode — every model predicts each vehicle alone, "
           "so its joint modes are the product of its marginals) and its length × width box at t along its heading. "
           "Red outlines: two predicted boxes that overlap, drawn at the first step they do, its time beside them and "
           "in the title. Per set: the scenes with the most predicted overlaps (where any has one), with the median "
           "minSFDE_1 (a typical one) and with the most vehicles; {who}. Titles: minSADE_1 / minSFDE_1 (m) and the "
           "overlapping pairs of the predicted and of the recorded futures.")

Emit = Callable[[Any, str, str], None]


@dataclass(frozen=True)
class Drawer:
    """Where a picture's futures come from: a label, its colour, the model and what it is fed with."""

    label: str
    colour: str
    model: Any
    features: FeatureConfig


def select(groups: SceneGroups, which: Sequence[int] | np.ndarray) -> SceneGroups:
    """The scenes ``which`` (positions in ``groups``) as a ``SceneGroups`` of their own."""
    which = np.asarray(which, dtype=np.int64)
    pieces = [groups.index[groups.start[g]:groups.start[g + 1]] for g in which]
    return SceneGroups(np.concatenate(pieces) if pieces else np.zeros(0, np.int64),
                       np.r_[0, np.cumsum(groups.sizes[which])].astype(np.int64), groups.recording[which],
                       groups.frame[which], groups.stride, groups.split)


def pick_scenes(errors: SceneErrors) -> list[tuple[str, int]]:
    """[(kinds, scene)]: the scene with the most predicted overlaps (neighbouring pairs, then any; left out
    when none has one), the typical one (median minSFDE_1) and the densest, each scene once (its kinds
    joined by ", ")."""
    n = len(errors)
    if n == 0:
        return []
    order = np.arange(n)
    picks: dict[int, list[str]] = {}
    if errors.overlap.any():
        picks.setdefault(int(np.lexsort((order, -errors.overlap.astype(int), -errors.overlap_pairs))[0]),
                         []).append("overlaps")
    k1 = list(errors.ks).index(1) if 1 in errors.ks else 0
    sfde = errors.sfde[:, k1]
    finite = np.flatnonzero(np.isfinite(sfde))
    if len(finite):
        ranked = finite[np.argsort(sfde[finite], kind="stable")]
        picks.setdefault(int(ranked[len(ranked) // 2]), []).append("typical")
    picks.setdefault(int(np.argmax(errors.vehicles)), []).append("dense")
    return [(", ".join(kinds), g) for g, kinds in picks.items()]


def stored_scene_errors(results_dir: Path, variant: str, checkpoint: Path | None) -> SceneErrors | None:
    """The per-scene numbers the benchmark kept for ``variant``: those of the drawn checkpoint's seed
    (``runs/<variant>/seed<k>``), else the variant's own, else its first seed's; None where none is kept."""
    from trajpool.benchmark.run import scene_errors_path  # the benchmark's file names, in one place

    seed = checkpoint.parent.name.removeprefix("seed") if checkpoint is not None else ""
    paths = [result_paths(results_dir, variant, int(seed))[1]] if seed.isdigit() else []
    paths += [result_paths(results_dir, variant)[1]]
    paths += sorted((results_dir / "per_seed" / variant).glob("seed*.errors.npz"))
    for errors in paths:
        path = scene_errors_path(errors)
        if path.is_file():
            try:
                return SceneErrors.load(path)
            except ValueError as exc:
                log.warning("report: %s", exc)
    return None


def score_scenes(drawer: Drawer, dataset: Any, groups: SceneGroups, max_samples: int) -> tuple[SceneErrors, np.ndarray]:
    """(``SceneErrors``, their positions in ``groups``) of an even spread of the scenes holding at most
    about ``max_samples`` samples, scored here with ``drawer``'s model."""
    step = max(1, math.ceil(len(groups.index) / max(1, max_samples)))
    which = np.arange(0, len(groups), step)
    sub = select(groups, which)
    kept = [collect(pred, batch) for _, batch, pred in
            predictions(drawer.model, BatchAssembler(dataset, drawer.features), sub.index, batch_size=512)]
    return scene_errors(dataset, sub, join_batches(kept), JOINT_K), which


def chosen_scenes(dataset: Any, drawer: Drawer, stored: SceneErrors | None,
                  max_samples: int) -> tuple[SceneGroups, list[tuple[str, int]], int]:
    """(the scenes of the set, [(kinds, scene)] to draw, how many scenes they were chosen from);
    ``scenes.NoScenes`` where the split has none."""
    if stored is not None:
        groups = scene_groups(dataset, stored.split, stored.stride)
        where = {(int(r), int(f)): g for g, (r, f) in enumerate(zip(groups.recording, groups.frame))}
        at = np.array([where.get((int(r), int(f)), -1) for r, f in zip(stored.recording, stored.frame)], np.int64)
        at[(at >= 0) & (groups.sizes[np.maximum(at, 0)] != stored.vehicles)] = -1  # another dataset's scene
        if (at >= 0).any():
            return groups, [(k, int(at[i])) for k, i in pick_scenes(stored) if at[i] >= 0], len(stored)
        log.warning("report: the kept scene numbers do not fit %s; scoring its scenes here", dataset.path)
    groups = require_scenes(scene_groups(dataset, "test"))
    errors, which = score_scenes(drawer, dataset, groups, max_samples)
    return groups, [(k, int(which[i])) for k, i in pick_scenes(errors)], len(errors)


def scene_of(dataset: Any, groups: SceneGroups, g: int, drawer: Drawer | None, set_name: str = "test",
             marks: dict[int, np.ndarray] | None = None) -> WholeScene:
    """Scene ``g`` of ``groups`` with ``drawer``'s most likely futures (one batch of its vehicles), its
    minSADE_1 / minSFDE_1 (``scene_numbers``); ``drawer`` None: the recorded tracks only."""
    idx = groups.index[groups.start[g]:groups.start[g + 1]]
    rows = np.asarray(dataset.samples["row"])[idx]
    tracks = dataset.tracks
    origin = np.stack((np.asarray(tracks["x"])[rows], np.asarray(tracks["y"])[rows]), axis=-1).astype(np.float64)
    length, width = vehicle_sizes(np.asarray(tracks["length"])[rows], np.asarray(tracks["width"])[rows])
    sade: float | None = None
    sfde: float | None = None
    pred_xy: np.ndarray | None = None
    if drawer is not None:
        [(_, batch, pred)] = list(predictions(drawer.model, BatchAssembler(dataset, drawer.features), idx,
                                              batch_size=len(idx)))
        kept = collect(pred, batch)
        numbers = scene_numbers(kept, origin, length, width, float(dataset.config.d_lat),
                                float(dataset.config.d_lon), ks=(1,))
        sade, sfde, pred_xy = float(numbers["sade"][0]), float(numbers["sfde"][0]), origin[:, None] + kept["point"]
    else:
        batch = BatchAssembler(dataset, FeatureConfig())(idx)
        kept = {"fut": batch.fut_xy.double().numpy(), "heading": batch.ego_heading.double().numpy()}
    rec = int(groups.recording[g])
    names = [r.name for r in dataset.recordings]
    bounds = (marks or {}).get(rec)
    return WholeScene(vehicle=np.asarray(dataset.sample_keys(idx)["vehicle"]).astype(np.int64), origin=origin,
                      hist=origin[:, None] + batch.hist_xy.detach().cpu().double().numpy(),
                      fut=origin[:, None] + kept["fut"], pred=pred_xy, heading=np.asarray(kept["heading"]),
                      length=length, width=width, recording=names[rec] if 0 <= rec < len(names) else str(rec),
                      frame=int(groups.frame[g]), set_name=set_name, model=drawer.label if drawer else "",
                      colour=drawer.colour if drawer else "k", sade=sade, sfde=sfde,
                      lane_bounds=None if bounds is None else tuple(float(b) for b in bounds))


# --- the report's section ----------------------------------------------------------------------------

def _model_choice(found: Collected, scene_model: str | None) -> tuple[str, Path] | None:
    """(variant, checkpoint) of the model drawn: ``scene_model`` where given, else the report's best
    (``summary.best_model``), else the best of those with a checkpoint; None: no checkpoint at all."""
    candidates = {n: paths[0] for n, paths in found.checkpoints.items() if paths}
    if scene_model is not None:
        candidates = {n: p for n, p in candidates.items()
                      if scene_model in (n, display(n), (found.evals.get(n) or {}).get("model"))}
        if not candidates:
            raise InputError(scene_model, "no run with a checkpoint has this label or model name")
    best = S.best_model(found.evals)
    if best not in candidates:
        best = S.best_model(found.evals, list(candidates)) or next(iter(candidates), None)
    return None if best is None else (best, candidates[best])


def _baseline(found: Collected) -> str | None:
    """The strongest physics baseline overall at 5 s (the one the report's first line compares with)."""
    names = found.strongest.get("overall") or []
    name = names[4] if len(names) >= 5 else None
    return name if isinstance(name, str) and is_physics(name) else None


def drawers(found: Collected, scene_model: str | None = None) -> tuple[list[Drawer], str, Path] | None:
    """([the model, the strongest baseline], the model's variant, its checkpoint), or None without one."""
    from trajpool.models import create_model  # the model stack only where pictures are made
    from trajpool.train.run import open_run

    choice = _model_choice(found, scene_model)
    if choice is None:
        return None
    variant, checkpoint = choice
    base = _baseline(found)
    colours = looks([variant] + ([base] if base else []))
    run = open_run(checkpoint)
    model_colour = colours[variant].colour if not is_physics(variant) else BASELINE_COLOURS[0]
    out = [Drawer(display(variant), model_colour, run.model, run.features)]
    if base is not None and base != variant:
        model = create_model(base)
        colour = next(c for c in BASELINE_COLOURS if c != model_colour)
        out.append(Drawer(display(base), colour, model, feature_config_for(model)))
    return out, variant, checkpoint


def _set_data(results_dir: Path, root: Path) -> Path | None:
    """The dataset an evaluated set's results were made on (their recorded ``paths``)."""
    for path in sorted(results_dir.glob("*.json")):
        obj = load_json(path)
        if is_evaluation(obj) and (data := dataset_from_config(obj, root)) is not None:
            return data
    return None


def scene_sets(found: Collected) -> list[tuple[str, Path | None, Path | None]]:
    """[(set, its dataset, its results folder)]: a benchmark's test split and cross-scene sets, or the
    test split of a run's dataset (no results folder)."""
    if found.benchmark is None:
        return [("test", found.data, None)]
    return [(name, found.data if name == "test" else _set_data(folder, found.root), folder)
            for name, folder in results_folders(found.root).items()]


def set_pictures(name: str, data: Path, results_dir: Path | None, chosen: list[Drawer], variant: str,
                 checkpoint: Path, max_samples: int) -> tuple[list[tuple[str, list[WholeScene]]], int]:
    """([(kinds, [the scene per drawer])], the scenes chosen from) of one set; none where it has no scene."""
    dataset = open_dataset(data)
    stored = stored_scene_errors(results_dir, variant, checkpoint) if results_dir is not None else None
    try:
        groups, picks, pool = chosen_scenes(dataset, chosen[0], stored, max_samples)
    except TrajpoolError as exc:  # NoScenes: a set too sparse for scenes
        log.info("report: no whole scenes of %s: %s", name, exc)
        return [], 0
    marks = lane_markings(dataset)
    return [(kinds, [scene_of(dataset, groups, g, d, name, marks) for d in chosen]) for kinds, g in picks], pool


def add_whole_scenes(page: Page, emit: Emit, found: Collected, scene_model: str | None = None,
                     max_samples: int = 2048) -> None:
    """The "Whole scenes" section: per set two or three frames, the model's and the baseline's futures on
    each (``whole_scene_figure``); nothing at all where there is no checkpoint, dataset or scene."""
    if found.data is None and found.benchmark is None:
        return
    plan = drawers(found, scene_model)
    if plan is None:
        return
    chosen, variant, checkpoint = plan
    pictures = []
    for name, data, results_dir in scene_sets(found):
        if data is None:
            log.info("report: no whole scenes of %s: its dataset was not found", name)
            continue
        try:
            drawn, pool = set_pictures(name, data, results_dir, chosen, variant, checkpoint, max_samples)
        except TrajpoolError as exc:  # a dataset that cannot be opened: the other sets still drawn
            log.warning("report: no whole scenes of %s: %s", name, exc)
            continue
        pictures += [(name, kinds, scenes, pool) for kinds, scenes in drawn]
    if not pictures:
        return
    page.heading("Whole scenes")
    who = (f"{chosen[0].label} ({checkpoint}) in the upper panel of each pair, {chosen[1].label}, the strongest "
           "physics baseline, below it on the same frame" if len(chosen) > 1 else f"{chosen[0].label} ({checkpoint})")
    page.paragraph(CAPTION.format(who=who), cls="note")
    for name, kinds, scenes, pool in pictures:
        what = " and ".join(KINDS[k] for k in kinds.split(", "))
        first = scenes[0]
        emit(whole_scene_figure(scenes), f"whole_scene_{_file_part(name)}_{kinds.split(', ')[0]}",
             f"{name}: the scene with {what} of {pool} scenes — {first.recording}, frame {first.frame}, "
             f"{len(first)} vehicles")


def _file_part(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)
