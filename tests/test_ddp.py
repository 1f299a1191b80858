"""Two CPU processes (gloo) under torchrun == one process with twice the batch.

Every rank draws the same epoch order and takes its half of each global batch of 2b samples; DDP
averages the two ranks' gradients. The single process takes the mean loss over the same 2b samples.
The masked losses are means over valid (sample, step) elements, so the two agree exactly (up to
float summation order) when both halves hold the same number of valid steps: with partial futures
the DDP gradient would be ½(Σ₁/n₁ + Σ₂/n₂) instead of (Σ₁ + Σ₂)/(n₁ + n₂). The test trains on samples
with the full 5 s future (``full_future_training``: the others moved to the test split), where n₁ = n₂,
and expects equality to float tolerance.
(The loop adds 0·Σθ to the loss in both modes so that parameters unused in a phase get zero
gradients, not None: otherwise DDP stalls, and Adam's step counters of the maneuver heads would
differ between the two modes by the MSE-phase steps.)
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from train_data import make_dataset

pytestmark = pytest.mark.timeout(300)

COMMON = ["--model", "sgan", "--stride", "6", "--seed", "3", "mse_epochs=1", "nll_epochs=1",
          "maneuvers=true", "threads=1", "val_stride=4", "norm_samples=256", "prefetch=false",
          "model_args.enc_dim=16", "model_args.dec_dim=16", "model_args.mlp_dim=32", "model_args.pos_embed_dim=16"]


def _env() -> dict[str, str]:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    env.pop("WORLD_SIZE", None)
    return env


def full_future_training(data: Path) -> Path:
    """The dataset with its training samples that lack the full 5 s future moved to the test split."""
    split = np.load(data / "samples" / "split.npy")
    short = np.load(data / "samples" / "fut_frames.npy") < 50
    np.save(data / "samples" / "split.npy", np.where((split == 0) & short, np.int8(2), split))
    return data


def _epochs(run: Path) -> list[dict]:
    return [r for r in map(json.loads, (run / "metrics.jsonl").read_text().splitlines()) if r["event"] == "epoch"]


def test_two_process_ddp_matches_single_process_with_double_batch(tmp_path: Path) -> None:
    data = full_future_training(make_dataset(tmp_path / "ds"))
    single, ddp = tmp_path / "single", tmp_path / "ddp"
    subprocess.run([sys.executable, "-m", "trajpool", "train", "--data", str(data), "--out", str(single),
                    "batch_size=64", *COMMON], check=True, env=_env(), capture_output=True, timeout=240)
    proc = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                           "-m", "trajpool", "train", "--data", str(data), "--out", str(ddp), "batch_size=32",
                           *COMMON], env=_env(), capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]

    a, b = _epochs(single), _epochs(ddp)
    assert [r["step"] for r in a] == [r["step"] for r in b] and len(a) == 2
    for ra, rb in zip(a, b):
        assert ra["val_n"] == rb["val_n"]  # the two validation shards cover the split once
        # the validation loss is a mean of per-batch masked means weighted by batch size, so it depends on
        # how the split is cut into batches (two shards here): close, not equal. RMSE is exact sums.
        assert rb["val_loss"] == pytest.approx(ra["val_loss"], rel=2e-2)
        assert rb["val_rmse"] == pytest.approx(ra["val_rmse"], rel=1e-4, abs=1e-4)
        assert rb["train_loss"] == pytest.approx(ra["train_loss"], rel=1e-3, abs=1e-3)
    wa = torch.load(single / "last.pt", weights_only=True)
    wb = torch.load(ddp / "last.pt", weights_only=True)
    assert wb["world_size"] == 2 and wa["world_size"] == 1
    for k, v in wa["model"]["state_dict"].items():
        torch.testing.assert_close(wb["model"]["state_dict"][k], v, rtol=1e-4, atol=1e-5, msg=k)
    # only rank 0 wrote: one line per epoch, one summary
    assert json.loads((ddp / "summary.json").read_text())["world_size"] == 2
