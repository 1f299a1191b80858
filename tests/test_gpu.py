"""The CUDA path: skipped without a GPU, run with ``pytest -m gpu`` on a machine with one.

What must hold on a GPU: every model's forward and backward equal the CPU's (float32, within
reduction-order tolerance), the anchors and feature options run on the device, a training run with
bfloat16 autocast finishes with finite losses and a checkpoint, and an evaluation gives the CPU's
numbers.
"""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from trajpool.data.synthetic import random_batch
from trajpool.models import MODELS, create_model
from trajpool.models.losses import maneuver_loss, nll_loss
from trajpool.models.zoo import PHYSICS_BASELINES

pytestmark = [pytest.mark.gpu,
              pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")]


@pytest.mark.parametrize("name", MODELS.names())
@pytest.mark.parametrize("anchor", ["none", "speed"])
def test_forward_and_backward_equal_the_cpu(name: str, anchor: str) -> None:
    torch.manual_seed(0)
    kwargs = {} if name in PHYSICS_BASELINES else {"maneuvers": True, "anchor": anchor}
    cpu = create_model(name, **kwargs)
    gpu = create_model(name, **kwargs)
    gpu.load_state_dict(cpu.state_dict())
    gpu = gpu.cuda()
    batch = random_batch(16, cpu.representation, cpu.neighbourhood, seed=1)
    with torch.no_grad():
        a, b = cpu(batch, modes="all"), gpu(batch.to("cuda"), modes="all")
    torch.testing.assert_close(b.mean.cpu(), a.mean, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(b.log_weights.cpu(), a.log_weights, atol=1e-4, rtol=1e-4)
    if not cpu.trainable:
        return
    for model, dev in ((cpu, "cpu"), (gpu, "cuda")):
        model.train()
        bt = batch.to(dev)
        pred = model(bt, modes="true")
        (nll_loss(pred, bt) + maneuver_loss(pred, bt)).backward()
    for (n, p), (_, q) in zip(cpu.named_parameters(), gpu.named_parameters()):
        torch.testing.assert_close(q.grad.cpu(), p.grad, atol=1e-3, rtol=1e-3, msg=n)


def test_training_with_amp_and_evaluation_on_cuda(dataset, tmp_path) -> None:
    from trajpool.data.dataset import open_dataset
    from trajpool.evaluate.evaluate import evaluate_model
    from trajpool.models.config import ModelConfig
    from trajpool.train import train
    from trajpool.train.config import TrainConfig
    from trajpool.train.run import open_run

    cfg = TrainConfig(data=str(dataset), model="csp", out=str(tmp_path / "run"), device="cuda",
                      amp=True, mse_epochs=1, nll_epochs=1, max_steps=6, batch_size=32,
                      model_args=ModelConfig(maneuvers=True, anchor="speed"))
    cfg = replace(cfg, features=replace(cfg.features, frame="moving"))
    run_dir = train(cfg)
    run = open_run(run_dir)
    ds = open_dataset(dataset)
    on_gpu = evaluate_model(run.model, ds, "test", device="cuda", feature_config=run.features, bootstrap=0)
    on_cpu = evaluate_model(run.model.cpu(), ds, "test", device="cpu", feature_config=run.features, bootstrap=0)
    for k in range(5):
        assert on_gpu["subsets"]["overall"]["rmse"][k] == pytest.approx(on_cpu["subsets"]["overall"]["rmse"][k],
                                                                         rel=1e-3, abs=1e-3)
