"""Deterministic evaluation of a model over a whole split (docs/reference.md §7), in fixed order, no sampling.

``evaluate_model`` returns the evaluation's JSON object (fields are only ever added, never renamed):
``{"model", "horizon", "split", "stride", "keep_weight", "subsets": {"overall"|"keep"|"merge"|"left"|"right":
{"n", "rmse": [5], "nll": [5], "ade", "fde", "min_ade", "min_fde", "n_split", "vehicles",
"rmse_ci": [[low, high] | null × 5]}}, "maneuver_accuracy", "confusion", "maneuver_metrics", "bootstrap",
"versions", …}``. ``maneuver_metrics`` (null without the maneuver module):
``{"lat"|"lon": {"precision"|"recall"|"auroc": {class name: v | null}, "ece": v | null}}``, defined in
``maneuvers.py``, on the same keep-weighted samples as "overall".
All models are decoded with ``modes="all"`` (9 maneuver combinations when the model has the maneuver
module): the point prediction is the mean of the most probable mode, the NLL the full mixture
(``models.losses.nll_xy``: Cartesian metres, Jacobian for polar outputs), minADE/minFDE over the modes.

Stratified (``stride`` K > 1): only keep samples are thinned (``samples.stratified_indices``); each
subset's ``n`` is the number evaluated, ``n_split`` the number in the split, and "overall" weights the
keep samples by ``keep_weight`` so that it estimates the whole split (every metric of it, and the
maneuver accuracy; ``confusion`` keeps the raw counts of the evaluated samples, ``confusion["weighted"]``
the reweighted ones). ``rmse_ci`` is a 95 % vehicle
(cluster) bootstrap interval (``bootstrap.py``), seeded by ``ci_seed``; ``bootstrap=0`` gives nulls.

``evaluate_scenes`` is the scene pass (``scenes.py``): the model run on the samples of the split's scenes
only, and the ``scenes`` object of the result with its ``SceneErrors``.
"""

from __future__ import annotations

import logging
from dataclasses import fields, replace
from typing import TYPE_CHECKING, Any, Callable, Iterator, Literal, overload

import numpy as np
import torch

from trajpool.data.batch import BatchAssembler
from trajpool.evaluate import conventions
from trajpool.evaluate.bootstrap import LEVEL, interval_json, rmse_cis
from trajpool.evaluate.consistency import JOINT_MODES
from trajpool.evaluate.maneuvers import maneuver_metrics
from trajpool.evaluate.metrics import HORIZONS, SubsetSums, keep_class_weights, squared_error, summarise
from trajpool.evaluate.phases import lane_change_times, phase_table
from trajpool.evaluate.sample_metrics import SAMPLE_METRICS
from trajpool.evaluate.samples import SUBSETS, SampleErrors, split_class_counts, stratified_indices, vehicle_ids
from trajpool.evaluate.scenes import (
    JOINT_K,
    SCENE_STRIDE,
    SceneErrors,
    collect,
    join_batches,
    require_scenes,
    scene_errors,
    scene_groups,
    scene_summary,
)
from trajpool.features import feature_config_for
from trajpool.models.losses import nll_xy
from trajpool.progress import Progress
from trajpool.runtime import CpuShare, autocast, keep_freed_memory
from trajpool.versions import all_versions

if TYPE_CHECKING:
    from trajpool.data.batch_types import Batch
    from trajpool.models.prediction import Prediction
    from trajpool.models.protocol import PredictingModule

log = logging.getLogger(__name__)


def batches(indices: np.ndarray, batch_size: int):
    """Consecutive chunks of ``indices`` (the last one may be short)."""
    for start in range(0, len(indices), batch_size):
        yield indices[start:start + batch_size]


def predictions(model: PredictingModule, assembler: Callable, indices: np.ndarray, *, batch_size: int = 512,
                device: torch.device | str = "cpu", amp: bool = False, cpu_bf16: bool = False, modes: str = "all",
                cpu_share: CpuShare | None = None, progress: bool | str = False
                ) -> Iterator[tuple[np.ndarray, Batch, Prediction]]:
    """``model`` run over ``indices`` in order, ``batch_size`` at a time: (the chunk of indices, its batch
    on ``device``, the model's prediction with ``modes``), the prediction in inference mode and under
    ``autocast`` (``amp``: bfloat16 on CUDA; ``cpu_bf16``: bfloat16 on CPU). The model is in eval mode
    while the chunks are taken, and back in its own mode when they are done (or the generator is closed).
    ``cpu_share`` (optional) is polled before each chunk is assembled (trajpool/runtime.py).
    ``progress``: a ``trajpool.progress.Progress`` over the samples (a string: its description), each
    chunk counted once its consumer is done with it; off by default (validation, single predictions)."""
    device = torch.device(device)
    cpu_cast = cpu_bf16 and device.type == "cpu"
    was_training = model.training
    bar = Progress(len(indices), progress if isinstance(progress, str) else "predicting", "sample",
                   enabled=bool(progress))
    finished = False
    model.eval()
    try:
        for chunk in batches(np.asarray(indices, dtype=np.int64), batch_size):
            if cpu_share is not None:
                cpu_share.poll()
            batch = assembler(chunk).to(device)
            cast = torch.autocast("cpu", dtype=torch.bfloat16) if cpu_cast else autocast(device, amp)
            with torch.inference_mode(), cast:
                pred = model(batch, modes=modes)
            yield chunk, batch, pred
            bar.update(len(chunk))
        finished = True
    finally:
        bar.close(final=finished)
        model.train(was_training)


@torch.no_grad()
def accumulate(model: PredictingModule, assembler: Callable, indices: np.ndarray, *, batch_size: int = 512,
               device: torch.device | str = "cpu", amp: bool = False,
               loss_fn: Callable | None = None,
               sample_errors: list[np.ndarray] | None = None,
               maneuver_probs: list[np.ndarray] | None = None,
               lateral_errors: list[np.ndarray] | None = None,
               point_sums: dict[str, SubsetSums] | None = None,
               progress: bool | str = False) -> tuple[SubsetSums, float, int]:
    """One pass over ``indices`` in order (``predictions``): metric sums, and Σ of ``loss_fn(model, batch)``
    × batch size.

    ``loss_fn`` (optional) computes the training loss (``modes="true"``) for validation, under the same
    autocast as the predictions.
    ``sample_errors`` (optional): a list that receives each batch's (B, 25) float32 squared errors of the
    point prediction, NaN where masked, in the order of ``indices`` (for the bootstrap).
    ``maneuver_probs`` (optional): a list that receives, for a model with maneuver heads, each batch's
    (B, 8) float32 rows of ``maneuver_rows`` (split them with ``maneuver_fields``); nothing otherwise.
    ``point_sums`` (optional): the sums of the other point conventions (``evaluate.conventions``), filled
    for a model with the nine maneuver modes.
    ``progress``: passed to ``predictions`` (off for validation).
    """
    device = torch.device(device)
    if device.type == "cpu":  # each batch's 9-mode buffers reused, not faulted in again (+5-10 % here)
        keep_freed_memory()
    sums, loss_sum, n = SubsetSums(metric_names=tuple(SAMPLE_METRICS.names())), 0.0, 0
    # at most the threads set now, fewer while other processes hold cores (trajpool/runtime.py)
    cpu_share = CpuShare(torch.get_num_threads(), enabled=device.type == "cpu")
    try:
        for chunk, batch, pred in predictions(model, assembler, indices, batch_size=batch_size, device=device,
                                              amp=amp, cpu_share=cpu_share, progress=progress):
            if loss_fn is not None:
                with autocast(device, amp):
                    loss_sum += float(loss_fn(model, batch)) * len(chunk)
            pred = _float(pred)
            lat_pred = pred.lat_logits.argmax(-1) if pred.lat_logits is not None else None
            lon_pred = pred.lon_logits.argmax(-1) if pred.lon_logits is not None else None
            sums.add(point_xy=pred.point_xy.float(), modes_xy=pred.mean_xy.float(),
                     nll=nll_xy(pred, batch).float(), fut_xy=batch.fut_xy.float(), fut_mask=batch.fut_mask,
                     cls=batch.cls, lat=batch.lat, lon=batch.lon, lat_pred=lat_pred, lon_pred=lon_pred,
                     metrics={name: SAMPLE_METRICS.get(name)(pred, batch) for name in sums.metric_names})
            if sample_errors is not None:
                sq = squared_error(pred.point_xy.float(), batch.fut_xy.float(), batch.fut_mask)
                sample_errors.append(torch.where(batch.fut_mask, sq, torch.nan).cpu().numpy().astype(np.float32))
            if lateral_errors is not None:  # the x part of each squared error (the lane-change phases)
                dx2 = (pred.point_xy[..., 0].float() - batch.fut_xy[..., 0].float()) ** 2
                lateral_errors.append(torch.where(batch.fut_mask, dx2, torch.nan).cpu().numpy().astype(np.float32))
            if point_sums is not None and conventions.applies(pred):
                conventions.add_points(point_sums, pred, batch)
            if maneuver_probs is not None and lat_pred is not None and lon_pred is not None:
                maneuver_probs.append(maneuver_rows(pred, batch))
            n += len(chunk)
    finally:
        torch.set_num_threads(cpu_share.max_threads)
    return sums, loss_sum, n


def maneuver_rows(pred, batch) -> np.ndarray:
    """(B, 8) float32 [P(lat) (3), P(lon) (3), true lat, true lon] of a batch, in one device transfer
    (labels 0–2 are exact in float32), so collecting them costs evaluation nothing measurable."""
    rows = torch.cat((torch.softmax(pred.lat_logits.float(), -1), torch.softmax(pred.lon_logits.float(), -1),
                      batch.lat.view(-1, 1).float(), batch.lon.view(-1, 1).float()), dim=1)
    return rows.cpu().numpy().astype(np.float32, copy=False)


def maneuver_fields(parts: list[np.ndarray], n: int) -> dict[str, np.ndarray]:
    """The optional ``SampleErrors`` fields (lat, lon, lat_prob, lon_prob) from ``maneuver_rows`` batches
    covering all ``n`` samples; {} when the model has no maneuver heads (or nothing was evaluated)."""
    rows = np.concatenate(parts) if parts else np.zeros((0, 8), np.float32)
    if len(rows) == 0 or len(rows) != n:
        return {}
    return {"lat_prob": rows[:, 0:3], "lon_prob": rows[:, 3:6],
            "lat": rows[:, 6].astype(np.int8), "lon": rows[:, 7].astype(np.int8)}


def _float(pred):
    """A Prediction with float32 tensors (after autocast); unchanged when already float32."""
    changes = {f.name: getattr(pred, f.name).float() for f in fields(pred)
               if isinstance(getattr(pred, f.name), torch.Tensor) and getattr(pred, f.name).is_floating_point()
               and getattr(pred, f.name).dtype != torch.float32}
    return replace(pred, **changes) if changes else pred


@overload
def evaluate_model(model: PredictingModule, dataset, split: str = ..., horizon: str = ..., *,
                   stride: int = ..., batch_size: int = ..., device: torch.device | str = ..., amp: bool = ...,
                   feature_config=..., bootstrap: int = ..., ci_seed: int = ...,
                   return_errors: Literal[False] = ...) -> dict[str, Any]: ...


@overload
def evaluate_model(model: PredictingModule, dataset, split: str = ..., horizon: str = ..., *,
                   stride: int = ..., batch_size: int = ..., device: torch.device | str = ..., amp: bool = ...,
                   feature_config=..., bootstrap: int = ..., ci_seed: int = ...,
                   return_errors: Literal[True]) -> tuple[dict[str, Any], SampleErrors]: ...


def evaluate_model(model: PredictingModule, dataset, split: str = "test", horizon: str = "deo", *,
                   stride: int = 1, batch_size: int = 512, device: torch.device | str = "cpu",
                   amp: bool = False, feature_config=None, bootstrap: int = 1000, ci_seed: int = 0,
                   return_errors: bool = False) -> dict[str, Any] | tuple[dict[str, Any], SampleErrors]:
    """Metrics of ``model`` on ``split`` (keep samples thinned by ``stride``): the result object, and with
    ``return_errors`` also its ``SampleErrors`` (for paired comparisons, seeds and tables)."""
    if horizon not in HORIZONS:
        raise ValueError(f"unknown horizon {horizon!r}; valid: {', '.join(HORIZONS)}")
    if bootstrap < 0:
        raise ValueError(f"bootstrap must be ≥ 0 resamples, got {bootstrap}")
    fc = feature_config if feature_config is not None else feature_config_for(model)
    indices, keep_weight = stratified_indices(dataset, split, stride)
    # any module that returns a Prediction is evaluated (the tests' stand-ins): a name and maneuver
    # heads are read where it has them (every trajpool model does: models.protocol.TrajectoryPredictor)
    log.info("evaluating %s on %d %s samples (stride %d on keep samples, keep weight %.3g)",
             getattr(model, "name", "model"), len(indices), split, stride, keep_weight)
    model = model.to(device)
    parts: list[np.ndarray] = []
    probs: list[np.ndarray] = []
    lateral: list[np.ndarray] = []
    point_sums: dict[str, SubsetSums] = {}
    sums, _, _ = accumulate(model, BatchAssembler(dataset, fc), indices, batch_size=batch_size,
                            device=device, amp=amp, sample_errors=parts, maneuver_probs=probs, lateral_errors=lateral,
                            point_sums=point_sums, progress=f"evaluating {getattr(model, 'name', 'model')}")
    tau, lc_cls, lc_event = lane_change_times(dataset, indices)
    errors = SampleErrors(indices, np.asarray(dataset.samples["cls"])[indices], vehicle_ids(dataset, indices),
                          np.concatenate(parts) if parts else np.zeros((0, 25), np.float32), keep_weight,
                          split_class_counts(dataset, split), **maneuver_fields(probs, len(indices)),
                          sq_lat=np.concatenate(lateral) if lateral else np.zeros((0, 25), np.float32),
                          lc_tau=tau, lc_cls=lc_cls, lc_event=lc_event)
    out = {"model": str(getattr(model, "name", type(model).__name__)), "horizon": horizon, "split": split,
           "stride": int(stride), "keep_weight": keep_weight}
    out.update(summarise(sums, horizon, class_weights=keep_class_weights(keep_weight)))
    out["maneuver_metrics"] = maneuver_metrics(errors, bootstrap, ci_seed)
    out["phases"] = phase_table(errors)  # the lane-change classes by time to the crossing
    out["point_conventions"] = conventions.convention_table(point_sums, horizon, keep_class_weights(keep_weight))
    add_sample_counts(out, errors)
    add_intervals(out, errors, bootstrap, ci_seed)
    out["maneuvers"] = bool(getattr(model, "maneuvers", False))
    out["representation"] = model.representation
    out["output_space"] = str(getattr(model, "output_space", "native"))
    out["neighbourhood"] = model.neighbourhood
    out["versions"] = all_versions()
    return (out, errors) if return_errors else out


def add_sample_counts(result: dict[str, Any], errors: SampleErrors) -> None:
    """Per subset ``n_split`` (samples of the subset in the split) and ``vehicles`` (distinct, evaluated)."""
    for i, name in enumerate(SUBSETS):
        entry = result["subsets"][name]
        entry["n_split"] = int(errors.n_split.sum() if name == "overall" else errors.n_split[i - 1])
        entry["vehicles"] = errors.vehicles(name)


def add_intervals(result: dict[str, Any], errors: SampleErrors, n_boot: int, seed: int) -> None:
    """Per subset ``rmse_ci`` (vehicle bootstrap of the keep-weighted RMSE) and the method in ``bootstrap``."""
    cis = rmse_cis(errors, result["horizon"], n_boot, seed)
    for name in SUBSETS:
        entry = result["subsets"][name]
        entry["rmse_ci"] = interval_json(cis[name], entry["rmse"])
    result["bootstrap"] = {"resamples": int(n_boot), "seed": int(seed), "level": LEVEL, "unit": "vehicle",
                           "interval": "percentile"}


@torch.no_grad()
def evaluate_scenes(model: PredictingModule, dataset, split: str = "test", *, stride: int = SCENE_STRIDE,
                    batch_size: int = 512, device: torch.device | str = "cpu", amp: bool = False, feature_config=None,
                    bootstrap: int = 1000, ci_seed: int = 0,
                    joint: str = "product") -> tuple[dict[str, Any], SceneErrors]:
    """(the ``scenes`` object, its ``SceneErrors``) of ``model`` on the scenes of ``split`` at frames
    t ≡ 0 mod ``stride`` (``scenes.py``): only the scenes' samples are predicted. ``scenes.NoScenes``
    (a ``TrajpoolError`` saying why) when the split has no scene. ``joint``: the scene distribution whose
    joint modes are scored (``scenes.JOINTS``: the product of the marginals, or it conditioned on
    collision-free futures, ``consistency.py``)."""
    if joint not in JOINT_MODES:
        raise ValueError(f"joint must be one of {sorted(JOINT_MODES)}, got {joint!r}")
    groups = require_scenes(scene_groups(dataset, split, stride))
    fc = feature_config if feature_config is not None else feature_config_for(model)
    log.info("scenes of %s: %d frames (every %d), %d samples", getattr(model, "name", "model"), len(groups), stride,
             len(groups.index))
    model = model.to(device)
    kept = [collect(_float(pred), batch, modes=JOINT_MODES[joint] is not None) for _, batch, pred in
            predictions(model, BatchAssembler(dataset, fc), groups.index, batch_size=batch_size, device=device,
                        amp=amp, progress=f"scenes of {getattr(model, 'name', 'model')}")]
    errors = scene_errors(dataset, groups, join_batches(kept), JOINT_K, joint, JOINT_MODES[joint])
    return scene_summary(errors, bootstrap, ci_seed), errors
