"""The training loop. ``train`` reads top to bottom (nanoGPT style): ``configure`` (the config, the
checkpoint a resume continues), ``setup`` (seeds, device, threads), ``load_data``, ``make_model``, the
optimizer and the ``LoopState`` (``train/state.py``; ``restore`` on a resume), then ``Training.run_epoch``
until the run is done (its steps ``train_step``, then ``validate_and_checkpoint``) and ``Training.finish``
(summary.json).

Recipe (docs/reference.md §6): Adam, phase "mse" (masked MSE of the position outputs, the true maneuvers fed to the
decoder) for ``mse_epochs``, then phase "nll" (masked NLL of the full target + maneuver cross-entropy)
for ``nll_epochs``. Every epoch ends with a validation pass (phase loss, RMSE and NLL at 1–5 s), and
so does a stop by ``max_steps`` inside an epoch (a ``"partial"`` epoch record; it leaves the early-stopping
state alone, so a resumed run takes the same steps). Early stopping works per phase: after ``patience``
epochs without a better validation loss the MSE phase hands over to the NLL phase, the NLL phase ends
the run. ``best.pt`` is the validated checkpoint with the lowest loss among those of the latest phase
that produced one (``take_best``: the first NLL checkpoint always replaces an MSE one, whose maneuver
heads and σ never trained), with its ``"phase"``; ``summary.json`` says which phases ran
(``phases_run``, ``nll_phase_ran``). ``last.pt`` is the state after the latest step taken, for
``--resume``. The run records the code versions (``trajpool.versions``) and its dataset's versions in
``config.json``, ``summary.json`` and every checkpoint (those the run started with, on a resume).

Determinism: the epoch's sample order is a permutation drawn from ``numpy.random.default_rng([seed,
epoch])`` (no state to carry), the model is initialised after ``torch.manual_seed(seed)``, and
``last.pt`` stores the torch/numpy/python RNG states, so a resumed run takes exactly the steps an
uninterrupted one would have taken.
"""

from __future__ import annotations

import gc
import json
import logging
import math
import os
import random
import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np
import torch

from trajpool import versions
from trajpool.data.batch import BatchAssembler
from trajpool.data.dataset import LANE_MAP_FILE, open_dataset, require_current
from trajpool.data.prepare import too_small_to_train
from trajpool.errors import TrajpoolError
from trajpool.evaluate.evaluate import accumulate
from trajpool.evaluate.metrics import finite_or_none, summarise
from trajpool.formatting import fmt
from trajpool.io import read_jsonl, write_json_atomic, write_text_atomic
from trajpool.models import create_model, losses
from trajpool.models.checkpoint import model_from_state, model_state
from trajpool.models.normalization import feature_stats
from trajpool.models.protocol import TrajectoryPredictor, as_module
from trajpool.progress import StepProgress
from trajpool.runtime import autocast, available_cpus, configure_cpu
from trajpool.runtime_checks import check_output_dir, checkpoint_bytes
from trajpool.train import distributed as D
from trajpool.train.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from trajpool.train.config import TrainConfig, to_toml
from trajpool.train.run import portable_path, recorded_path
from trajpool.train.scalars import Scalars
from trajpool.train.state import LoopState, end_of_epoch, phases_run, take_best

log = logging.getLogger(__name__)


# --- small pieces ------------------------------------------------------------------------------------

def epoch_order(indices: np.ndarray, seed: int, epoch: int) -> np.ndarray:
    """The epoch's shuffled training indices: a pure function of (seed, epoch), identical on every rank."""
    return np.random.default_rng([seed, epoch]).permutation(indices)


def phase_loss(model: torch.nn.Module, batch, phase: str, maneuver_weight: float = 1.0,
               maneuvers_in_mse: bool = False) -> torch.Tensor:
    """MSE phase: masked MSE of mode 0's positions (+ the weighted maneuver loss with
    ``maneuvers_in_mse``); NLL phase: masked NLL + weighted maneuver loss."""
    pred = model(batch, modes="true")
    if phase == "mse" and not maneuvers_in_mse:
        return losses.mse_loss(pred, batch)
    maneuver = losses.maneuver_loss(pred, batch)  # before the fit: the order autograd accumulates in
    fit = losses.mse_loss(pred, batch) if phase == "mse" else losses.nll_loss(pred, batch)
    return fit + maneuver_weight * maneuver


def run_versions(ckpt: dict[str, Any] | None, dataset) -> dict[str, Any]:
    """``{"versions", "dataset_versions", "lane_map"}`` the run records: the code's and its dataset's
    versions and the dataset's lane map (digest, source, roads: ``data/lanes.py``) now, or on a resume
    those the run started with (None when it predates them), so that a run shaped by two versions
    never reads as current."""
    now = {"versions": versions.all_versions()["code"], "dataset_versions": dataset.meta.get("versions"),
           "lane_map": dataset.meta.get("lane_map")}
    if ckpt is None:
        return now
    started = {k: ckpt.get(k) for k in now}
    if started != now:
        log.warning("resuming a run started with versions %s (now %s): it keeps recording the ones it started with",
                    started, now)
    return started


def prefetched(fn, items: Iterable, enabled: bool) -> Iterator:
    """``fn(item)`` for each item, computing the next one in a background thread while this one is used."""
    if not enabled:
        for item in items:
            yield fn(item)
        return
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="trajpool-batch") as pool:
        pending = None
        for item in items:
            nxt = pool.submit(fn, item)
            if pending is not None:
                yield pending.result()
            pending = nxt
        if pending is not None:
            yield pending.result()


def build_model(cfg: TrainConfig) -> TrajectoryPredictor:
    try:
        return create_model(cfg.model, cfg.model_args)
    except (KeyError, TypeError, ValueError) as exc:
        raise TrajpoolError(f"cannot build model {cfg.model!r}: {exc}") from None


def _append_jsonl(path: Path, record: dict[str, Any]) -> None:
    with path.open("a") as f:
        f.write(json.dumps(record, allow_nan=False, default=finite_or_none) + "\n")


def _clean(x: Any) -> Any:
    if isinstance(x, float):
        return finite_or_none(x)
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x


def _nonfinite_message(what: str, value: float, step: int, epoch: int, phase: str, batch) -> str:
    """Names the batch (step, sample indices) whose loss or gradient is NaN/inf; nothing is saved for it."""
    idx = batch.index.tolist()
    shown = ", ".join(map(str, idx[:16])) + (f", … ({len(idx)} samples)" if len(idx) > 16 else "")
    return (f"training {what} became {value} at step {step} (epoch {epoch + 1}, {phase}) on the batch of "
            f"sample indices [{shown}]; stopped before the update, no checkpoint written for it; lower lr "
            "or check those samples' data")


# --- the steps of a run ------------------------------------------------------------------------------

def configure(config: TrainConfig, resume: str | Path | None) -> tuple[TrainConfig, dict[str, Any] | None,
                                                                        D.DistInfo]:
    """The run's config (on a resume the saved one, with ``max_steps`` from ``config``), the checkpoint
    it resumes (None for a fresh run) and the processes (``distributed.setup``); refuses a resume on
    another number of processes and a fresh run into a folder that holds one."""
    ckpt = None
    if resume is not None:
        ckpt = load_checkpoint(Path(resume) / "last.pt")
        saved = TrainConfig.from_dict(ckpt["config"])
        absolute = ckpt.get("data_absolute")  # recorded relative to the run folder (older runs: to where they started)
        data = str(recorded_path(saved.data, resume, absolute)) if isinstance(absolute, str) else saved.data
        config = replace(saved, out=str(resume), max_steps=config.max_steps, data=data)
    config.validate()
    out = Path(config.out)
    info = D.setup(config.device)
    if ckpt is not None and int(ckpt.get("world_size", 1)) != info.world:
        raise TrajpoolError(f"{out} was trained on {ckpt.get('world_size', 1)} process(es); resume it with the same "
                            f"number (now {info.world}) so the batches and the epoch position mean the same")
    if ckpt is None and (out / "last.pt").exists():
        raise TrajpoolError(f"{out} already holds a run (last.pt); continue it with --resume {out} "
                            "or choose another --out")
    return config, ckpt, info


def default_threads(device: torch.device, processes: int = 1) -> int:
    """Intra-op threads when the config says none: on CPU, this process's share of the cores. (The
    prefetch thread assembling the next batch is numpy only and needs no core of its own: measured
    on 2 cores at batch 128, 2 threads + prefetch ran 35–45 % faster than 1, csp 1,170 vs 850–940
    and sgan 1,330–1,370 vs 910–1,020 samples/s.)"""
    cores = available_cpus()
    if device.type != "cpu":
        return torch.get_num_threads()  # torch's own default: the GPU does the work
    return max(1, cores // max(processes, 1))


def run_threads(cfg: TrainConfig, ckpt: dict[str, Any] | None, device: torch.device, processes: int) -> int:
    """The run's intra-op thread count, fixed for the whole run: ``threads`` when given, on a resume the
    count the run started with, else ``default_threads``. Fixed because a matrix product's rounding
    depends on how many threads share it (measured: CSP's and Polar-Vr's NLL-phase gradient of the
    output layer differs between 1 and 2 threads, the encoder's between 2 and 3), so a run whose threads
    followed the machine's load gave other weights than the same seed on an idle machine."""
    if cfg.threads is not None:
        return cfg.threads
    recorded = ckpt.get("threads") if ckpt is not None else None
    return int(recorded) if isinstance(recorded, int) and recorded > 0 else default_threads(device, processes)


def setup(cfg: TrainConfig, ckpt: dict[str, Any] | None, info: D.DistInfo) -> tuple[torch.device, int]:
    """Seeds, the device (this process's GPU under DDP) and the threads (``run_threads``)."""
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed % 2**32)
    random.seed(cfg.seed)
    configure_cpu()  # denormals flushed, freed memory kept for the next step (trajpool/runtime.py)
    device = torch.device(cfg.device)
    threads = run_threads(cfg, ckpt, device, info.world)
    torch.set_num_threads(threads)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise TrajpoolError("--device cuda: no CUDA device is available (use --device cpu)")
        if info.enabled:
            device = torch.device("cuda", info.local_rank)
    return device, threads


@dataclass(frozen=True)
class TrainData:
    """The run's dataset and what the loop draws from it."""

    dataset: Any
    train_idx: np.ndarray
    val_idx: np.ndarray
    global_batch: int  # samples a step, over all processes
    steps_per_epoch: int  # the incomplete last global batch is dropped


def load_data(cfg: TrainConfig, ckpt: dict[str, Any] | None, info: D.DistInfo) -> TrainData:
    """The dataset (refused when older code prepared it), its training and validation indices, the
    class weights (those of the checkpoint on a resume) and the loss options."""
    dataset = open_dataset(cfg.data)
    require_current(dataset)  # labels or inputs of older code never train a model that looks current
    train_idx = dataset.split_indices("train", cfg.stride)
    val_idx = dataset.split_indices("val", cfg.val_stride or cfg.stride)
    global_batch = cfg.batch_size * info.world
    steps_per_epoch = len(train_idx) // global_batch
    why = too_small_to_train(dataset, global_batch, cfg.stride)  # no stride or batch_size mends that
    if why:
        raise TrajpoolError(why)
    if steps_per_epoch == 0:
        raise TrajpoolError(f"the training split has {len(train_idx)} samples (stride {cfg.stride}), fewer than "
                            f"one global batch of {global_batch}; lower batch_size or stride")
    return TrainData(dataset, train_idx, val_idx, global_batch, steps_per_epoch)


def make_model(cfg: TrainConfig, ckpt: dict[str, Any] | None) -> TrajectoryPredictor:
    """The checkpoint's model on a resume, else a new one (initialised after the seed); refused when
    it has nothing to train."""
    model = model_from_state(ckpt["model"]) if ckpt is not None else build_model(cfg)
    if not model.trainable:
        raise TrajpoolError(f"model {cfg.model!r} has nothing to train; evaluate it with "
                            f"`trajpool evaluate {cfg.model} --data …`")
    return model


def normalise(model: TrajectoryPredictor, assembler, train_idx: np.ndarray, cfg: TrainConfig) -> None:
    """The model's input normalisation, from ``norm_samples`` training samples (a fresh run's only)."""
    pick = np.random.default_rng([cfg.seed, 2**31]).permutation(len(train_idx))[:cfg.norm_samples]
    batch = assembler(np.sort(train_idx[pick]))
    model.set_normalization(*feature_stats(batch))


def parallel(model: TrajectoryPredictor, info: D.DistInfo, device: torch.device) -> torch.nn.Module:
    """What the training steps call: ``model`` in DistributedDataParallel over several processes."""
    module = as_module(model)
    if not info.enabled:
        return module
    device_ids = [device.index] if device.type == "cuda" else None
    return torch.nn.parallel.DistributedDataParallel(module, device_ids=device_ids)


def restore(ckpt: dict[str, Any], cfg: TrainConfig, optimizer: torch.optim.Optimizer, device: torch.device,
            steps_per_epoch: int) -> LoopState:
    """A resume: the optimizer's state, the loop state and the RNG states of the checkpoint."""
    optimizer.load_state_dict(ckpt["optimizer"])
    s = LoopState.from_checkpoint(ckpt, cfg)
    set_rng_state(ckpt["rng"], device)
    log.info("resuming %s at epoch %d, step %d (%d of %d steps into the epoch)", cfg.out, s.epoch, s.step,
             s.epoch_pos, steps_per_epoch)
    return s


@dataclass
class Training:
    """One run in training: what its steps share. ``model`` is what the training steps call (DDP over
    several processes), ``raw_model`` the module itself (optimizer, validation, checkpoints)."""

    cfg: TrainConfig
    info: D.DistInfo
    device: torch.device
    threads: int  # intra-op threads, fixed for the run (``run_threads``)
    data: TrainData
    model: torch.nn.Module
    raw_model: TrajectoryPredictor
    assembler: Any  # data.batch.BatchAssembler
    optimizer: torch.optim.Optimizer
    state: LoopState
    recorded: dict[str, Any]  # versions, dataset_versions and data_absolute, in every file the run writes
    scalars: Scalars = field(default_factory=Scalars)  # the metrics as TensorBoard scalars (``prepare_folder``)

    @property
    def out(self) -> Path:
        return Path(self.cfg.out)

    @property
    def metrics_path(self) -> Path:
        return self.out / "metrics.jsonl"

    def stored_config(self) -> dict[str, Any]:
        """The config as the run's files record it: ``data`` relative to the run folder, so that the folder
        moved or copied with its dataset still finds it (``train.run.recorded_path``; ``data_absolute``
        beside it says where it was)."""
        return {**asdict(self.cfg), "data": portable_path(self.cfg.data, self.out)}

    def record(self, record: dict[str, Any]) -> None:
        """One metrics.jsonl line (main process), and its numbers as TensorBoard scalars."""
        _append_jsonl(self.metrics_path, record)
        self.scalars.add(record)

    def prepare_folder(self, ckpt: dict[str, Any] | None) -> None:
        """The run folder before any work (main process): room for two checkpoints, metrics.jsonl as
        ``last.pt`` left it (a fresh run's removed), config.toml and config.json."""
        if not self.info.is_main:
            return
        cfg, out, metrics_path = self.cfg, self.out, self.metrics_path
        check_output_dir(out, 2 * checkpoint_bytes(self.raw_model))  # last.pt + best.pt; before any work
        if ckpt is None:  # a fresh run never appends to a stale log of a run that never checkpointed
            metrics_path.unlink(missing_ok=True)
        else:
            for stale in out.glob(".*.pt.*.tmp"):  # checkpoint writes a crash interrupted (not the real files)
                stale.unlink(missing_ok=True)
            if ckpt.get("metrics_bytes") is not None and metrics_path.exists():
                # lines written after last.pt (by a run killed later) are redone by this one: drop them
                with metrics_path.open("r+b") as f:
                    f.truncate(min(int(ckpt["metrics_bytes"]), metrics_path.stat().st_size))
        # TensorBoard beside metrics.jsonl, from the step training continues at (later events of an
        # earlier attempt hidden, like the metrics lines truncated above)
        self.scalars = Scalars.open(out / "tensorboard", purge_step=self.state.step)
        stored = self.stored_config()
        if self.data.dataset.path is not None:  # the run carries its dataset's lane map (``predict`` reads it)
            shutil.copyfile(self.data.dataset.path / LANE_MAP_FILE, out / LANE_MAP_FILE)
        origin = f"# paths relative to this folder (data: {self.recorded['data_absolute']} when trained)\n"
        write_text_atomic(out / "config.toml", origin + to_toml(stored))
        write_json_atomic(out / "config.json", {"train": stored, "feature": asdict(cfg.features),
                                                "world_size": self.info.world, "model": asdict(self.raw_model.config),
                                                **self.recorded})
        m = self.raw_model
        log.info("training %s (%s, %s, maneuvers=%s) on %d samples, %d steps/epoch of %d, %s",
                 m.name, m.representation, m.neighbourhood, m.maneuvers, len(self.data.train_idx),
                 self.data.steps_per_epoch, self.data.global_batch, self.device)

    def run_epoch(self) -> bool:
        """Train from where the loop stands to the end of the epoch, or to ``max_steps`` inside it; then
        validate and checkpoint (``validate_and_checkpoint``) and write ``last.pt``. True when
        ``max_steps`` ends the run (inside the epoch: the "stop" record, and ``last.pt`` with the RNG
        states of before the validation, so that a resumed run continues exactly)."""
        s, cfg, data, is_main = self.state, self.cfg, self.data, self.info.is_main
        phase, epoch, start = s.phase, s.epoch, s.epoch_pos
        order = epoch_order(data.train_idx, cfg.seed, epoch)
        steps = range(start, data.steps_per_epoch)
        gb = data.global_batch
        shares = (D.rank_slice(order[p * gb:(p + 1) * gb], self.info) for p in steps)  # this process's samples
        progress = StepProgress(data.steps_per_epoch, start, f"{self.raw_model.name} e{epoch + 1} {phase}",
                                cfg.log_every, is_main, log)
        self.model.train()
        t0 = time.perf_counter()
        loss_sum, loss_n = (s.epoch_loss_sum, s.epoch_loss_n) if start else (0.0, 0)
        stopped = False
        for pos, batch in zip(steps, prefetched(self.assembler, shares, cfg.prefetch)):
            value = self.train_step(batch.to(self.device, non_blocking=True), phase, epoch)
            s.step += 1
            s.epoch_pos = pos + 1
            loss_sum, loss_n = loss_sum + value, loss_n + 1
            s.epoch_loss_sum, s.epoch_loss_n = loss_sum, loss_n
            sps = (pos + 1 - start) * gb / max(time.perf_counter() - t0, 1e-9)
            progress.step(pos + 1, value, sps)
            if is_main and cfg.log_every and s.step % cfg.log_every == 0:
                self.record({"event": "step", "epoch": epoch + 1, "phase": phase, "step": s.step,
                             "loss": _clean(value), "samples_per_s": sps})
            if cfg.max_steps and s.step >= cfg.max_steps and pos + 1 < data.steps_per_epoch:
                stopped = True
                break
            if is_main and cfg.checkpoint_every and s.step % cfg.checkpoint_every == 0 \
                    and pos + 1 < data.steps_per_epoch:  # a crash loses at most checkpoint_every steps
                self.save_checkpoint("last.pt")
        progress.close()
        train_time = time.perf_counter() - t0
        s.train_s += train_time
        s.samples_seen += (s.epoch_pos - start) * gb
        train_loss = D.all_reduce_mean(loss_sum / max(loss_n, 1), self.info)
        if stopped:  # an early stop inside the epoch (max_steps): validated and checkpointed where it stands
            s.stop_reason = "max_steps"
            rng = rng_state(self.device)  # as before the validation: a resumed run continues exactly
            self.validate_and_checkpoint(phase, epoch, start, train_loss, train_time, partial=True)
            if is_main:
                self.save_checkpoint("last.pt", rng=rng)
                self.record({"event": "stop", "reason": "max_steps", "epoch": epoch + 1, "phase": phase,
                             "step": s.step, "train_loss": _clean(train_loss)})
            return True
        # the end of the epoch: validation, best checkpoint, early stopping, phase change
        self.validate_and_checkpoint(phase, epoch, start, train_loss, train_time, partial=False)
        stop = bool(cfg.max_steps and s.step >= cfg.max_steps and not s.done)
        if stop:
            s.stop_reason = "max_steps"
        if is_main:
            self.save_checkpoint("last.pt")
        return stop

    def train_step(self, batch, phase: str, epoch: int) -> float:
        """One optimizer step on ``batch``; its loss. A non-finite loss or gradient norm stops the run
        before the update (no NaN reaches the weights or a checkpoint)."""
        cfg, params = self.cfg, self.raw_model.parameters
        with autocast(self.device, cfg.amp):
            loss = phase_loss(self.model, batch, phase, cfg.maneuver_weight, cfg.maneuvers_in_mse)
            # every parameter takes part (the maneuver heads in the MSE phase, a pooling with no
            # neighbour in the batch): DDP's reducer waits for all of them. Adds exactly 0 to the loss
            # and gradients; done in one process too so that both step Adam's state identically.
            loss = loss + 0.0 * sum(p.sum() for p in params())
        value = float(loss.detach())
        if not math.isfinite(value):
            raise TrajpoolError(_nonfinite_message("loss", value, self.state.step + 1, epoch, phase, batch))
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip > 0:
            norm = float(torch.nn.utils.clip_grad_norm_(params(), cfg.grad_clip))
            if not math.isfinite(norm):
                raise TrajpoolError(_nonfinite_message("gradient norm", norm, self.state.step + 1, epoch, phase,
                                                       batch))
        self.optimizer.step()
        return value

    def validate(self) -> dict[str, Any]:
        """The phase loss, RMSE and NLL (1–5 s) on the validation samples, over all processes."""
        info, phase, cfg = self.info, self.state.phase, self.cfg
        sums, loss_sum, n = accumulate(
            self.raw_model, self.assembler, D.shard(self.data.val_idx, info), batch_size=cfg.eval_batch_size,
            device=self.device, amp=cfg.amp,
            loss_fn=lambda m, b: phase_loss(m, b, phase, cfg.maneuver_weight, cfg.maneuvers_in_mse))
        for name in sums.array_names():
            setattr(sums, name, D.all_reduce_sum(getattr(sums, name), info))
        tot = D.all_reduce_sum(np.array([loss_sum, n], np.float64), info)
        summary = summarise(sums)["subsets"]["overall"]
        return {"val_loss": float(tot[0] / tot[1]) if tot[1] else math.nan, "val_rmse": summary["rmse"],
                "val_nll": summary["nll"], "val_n": int(tot[1])}

    def validate_and_checkpoint(self, phase: str, epoch: int, start: int, train_loss: float, train_time: float,
                                partial: bool) -> None:
        """Validate where training stands: at the end of an epoch (then early stopping and the phase change,
        ``end_of_epoch``), or inside one where an early stop left it (``partial``: the loop state is kept
        as it is, for ``--resume``). Writes ``best.pt`` when ``take_best`` chooses this checkpoint, with
        the phase it was trained in, and the epoch record."""
        s, cfg = self.state, self.cfg
        steps_done = s.epoch_pos - start
        t1 = time.perf_counter()
        val = self.validate()
        val_time = time.perf_counter() - t1
        best = take_best(s, phase, val["val_loss"], epoch + 1, partial)
        if not partial:
            end_of_epoch(s, val["val_loss"], cfg)
        if best and self.info.is_main:
            self.save_checkpoint("best.pt", phase=phase)  # the loop may have moved to "nll"
        rate = steps_done * self.data.global_batch / max(train_time, 1e-9)
        record = {"event": "epoch", "epoch": epoch + 1, "phase": phase, "step": s.step, "partial": partial,
                  **({"epoch_pos": s.epoch_pos} if partial else {}),
                  "train_loss": _clean(train_loss), **{k: _clean(v) for k, v in val.items()},
                  "best": best, "epoch_train_s": train_time, "val_s": val_time, "train_samples_per_s": rate}
        if self.info.is_main:
            self.record(record)
            log.info("epoch %d (%s)%s: train loss %.4g, val loss %.4g, val RMSE %s m, %.1f s, %.0f samples/s%s",
                     epoch + 1, phase, f", stopped at step {s.step} ({s.epoch_pos} of {self.data.steps_per_epoch})"
                     if partial else "", train_loss, val["val_loss"],
                     " ".join(fmt(v) for v in val["val_rmse"]), train_time, rate,
                     " (best)" if best else "")

    def checkpoint(self, **extra: Any) -> dict[str, Any]:
        """The run checkpoint of where training stands (``extra`` replaces or adds entries)."""
        metrics_bytes = self.metrics_path.stat().st_size if self.metrics_path.exists() else 0  # resume truncates to it
        return {"model": model_state(self.raw_model), "optimizer": self.optimizer.state_dict(), "scheduler": None,
                **self.state.to_checkpoint(), "config": self.stored_config(),
                "feature_config": asdict(self.cfg.features),
                "world_size": self.info.world, "rng": rng_state(self.device), "metrics_bytes": metrics_bytes,
                "threads": self.threads,
                **self.recorded, **extra}

    def save_checkpoint(self, name: str, **extra: Any) -> None:
        save_checkpoint(self.out / name, self.checkpoint(**extra))

    def finish(self) -> None:
        """summary.json (main process): how the run ended, what best.pt holds, the phases that ran, speed."""
        if not self.info.is_main:
            return
        s, data = self.state, self.data
        epochs_done = [r for r in read_jsonl(self.metrics_path) if r.get("event") == "epoch" and not r.get("partial")]
        epoch_times = [r["epoch_train_s"] for r in epochs_done]
        ran = phases_run(s, data.steps_per_epoch)
        write_json_atomic(self.out / "summary.json", {
            "model": self.raw_model.name, "finished": bool(s.done), "stop_reason": s.stop_reason,
            "epochs": s.epoch, "steps": s.step, "best_epoch": s.best["epoch"],
            "best_val_loss": _clean(float(s.best["val_loss"])),
            "best_checkpoint": {k: _clean(v) for k, v in s.best.items()},
            "phases_run": ran, "nll_phase_ran": "nll" in ran, **self.recorded,
            "world_size": self.info.world, "device": str(self.device),
            "train_samples": int(len(data.train_idx)), "stride": self.cfg.stride,
            "train_samples_per_s": _clean(s.samples_seen / s.train_s) if s.train_s > 0 else None,
            "train_s": s.train_s, "samples_seen": s.samples_seen,
            "epoch_train_s": _clean(float(np.mean(epoch_times))) if epoch_times else None,
            "steps_per_epoch": data.steps_per_epoch,
            "threads": self.threads, "thread_changes": 0})


# --- the loop ----------------------------------------------------------------------------------------

def train(config: TrainConfig, *, resume: str | Path | None = None) -> Path:
    """Train one model; returns the run folder (config.toml/json, metrics.jsonl, best.pt, last.pt,
    summary.json). ``resume``: a run folder whose ``last.pt`` is continued (its saved config is used,
    except ``max_steps``, which is taken from ``config``)."""
    cfg, ckpt, info = configure(config, resume)
    if ckpt is not None and ckpt.get("done"):
        log.info("%s: the run has already finished; nothing to resume", cfg.out)
        D.teardown(info)
        return Path(cfg.out)
    device, threads = setup(cfg, ckpt, info)
    data = load_data(cfg, ckpt, info)

    raw_model = make_model(cfg, ckpt)  # checkpoints are written from the unwrapped module
    cfg = replace(cfg, features=cfg.features_for(raw_model))  # what is written (config, checkpoints) names them
    assembler = BatchAssembler(data.dataset, cfg.features)
    if ckpt is None:  # normalisation statistics from training samples only
        normalise(raw_model, assembler, data.train_idx, cfg)
    raw_model.to(device)
    model = parallel(raw_model, info, device)

    optimizer = torch.optim.Adam(raw_model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    state = LoopState.start(cfg) if ckpt is None else restore(ckpt, cfg, optimizer, device, data.steps_per_epoch)

    run = Training(cfg, info, device, threads, data, model, raw_model, assembler, optimizer, state,
                   recorded={**run_versions(ckpt, data.dataset), "data_absolute": os.path.abspath(cfg.data)})
    try:
        run.prepare_folder(ckpt)
        while not run.state.done:
            if run.run_epoch():  # max_steps
                break
        run.finish()
    finally:
        run.scalars.close()  # what was logged reaches the event file, also when training failed
    out = run.out
    D.barrier(info)
    if info.enabled:  # the DDP wrapper holds the process group (gloo's worker threads): free it, and any
        del run, model  # reference cycle through it, while the interpreter is fully alive; torn down at
        gc.collect()  # interpreter exit instead, a rank could abort (SIGABRT) after a finished run
    D.teardown(info)
    return out
