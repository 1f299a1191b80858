"""TensorBoard scalars of every run (``RUN/tensorboard/``, train/scalars.py) when the optional package is
installed; metrics.jsonl stays exactly what it was without them."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from trajpool.models.config import ModelConfig
from trajpool.train import TrainConfig, train
from trajpool.train.scalars import Scalars, scalars_of

needs_tensorboard = pytest.mark.skipif(importlib.util.find_spec("tensorboard") is None,
                                       reason="the optional tensorboard package is not installed")


def _config(dataset: Path, out: Path) -> TrainConfig:
    return TrainConfig(data=str(dataset), model="vlstm", out=str(out), batch_size=64, stride=3, val_stride=6,
                       mse_epochs=1, nll_epochs=1, max_steps=30, norm_samples=256, threads=1, log_every=10,
                       model_args=ModelConfig(maneuvers=True, embed_dim=8, enc_dim=16, dyn_dim=8, dec_dim=16))


def _records(run: Path) -> list[dict]:
    timing = ("samples_per_s", "_s")
    return [{k: v for k, v in json.loads(line).items() if not k.endswith(timing)}
            for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_the_scalars_of_a_record() -> None:
    step = {"event": "step", "epoch": 1, "phase": "mse", "step": 10, "loss": 2.5, "samples_per_s": 100.0}
    assert scalars_of(step) == {"train/loss": 2.5, "train/samples_per_s": 100.0}
    epoch = {"event": "epoch", "step": 20, "train_loss": 1.0, "val_loss": None, "val_rmse": [0.1, None, 0.3],
             "val_nll": [], "train_samples_per_s": 5}
    assert scalars_of(epoch) == {"epoch/train_loss": 1.0, "val/rmse_1s": 0.1, "val/rmse_3s": 0.3,
                                 "epoch/train_samples_per_s": 5.0}  # non-finite (null) values are skipped
    assert scalars_of({"event": "stop", "step": 3, "reason": "max_steps"}) == {}
    Scalars().add(step)  # without a writer: nothing, no error
    Scalars().close()


@needs_tensorboard
def test_a_run_writes_tensorboard_scalars_and_the_same_metrics(dataset: Path, tmp_path: Path, monkeypatch) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = train(_config(dataset, tmp_path / "tb"))
    events = list((run / "tensorboard").glob("events.out.tfevents.*"))
    assert len(events) == 1 and events[0].stat().st_size > 0
    acc = EventAccumulator(str(run / "tensorboard"))
    acc.Reload()
    assert {"train/loss", "val/loss", "val/rmse_1s", "val/rmse_5s", "epoch/train_loss"} <= set(acc.Tags()["scalars"])
    steps = [r for r in _records(run) if r["event"] == "step"]
    logged = acc.Scalars("train/loss")
    assert [e.step for e in logged] == [r["step"] for r in steps]
    assert [e.value for e in logged] == pytest.approx([r["loss"] for r in steps], rel=1e-6)
    # the same run without the package: no folder, and metrics.jsonl line for line as with it
    monkeypatch.setattr(Scalars, "open", classmethod(lambda cls, folder, purge_step=0: cls()))
    plain = train(_config(dataset, tmp_path / "plain"))
    assert not (plain / "tensorboard").exists()
    assert _records(plain) == _records(run)
