"""The two phases' losses (docs/reference.md §6): what each adds up, checked against the loss functions
and an independent cross-entropy; and the epoch order, a pure function of (seed, epoch)."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from trajpool.data.synthetic import random_batch
from trajpool.models import create_model, losses
from trajpool.train.loop import epoch_order, phase_loss


def _model_and_batch():
    torch.manual_seed(0)
    return create_model("vlstm", maneuvers=True, enc_dim=16, dec_dim=16), random_batch(16, "cartesian", seed=1)


def _ce(pred, batch) -> torch.Tensor:
    return F.cross_entropy(pred.lat_logits, batch.lat) + F.cross_entropy(pred.lon_logits, batch.lon)


def test_mse_phase_is_the_masked_mse_alone_and_nll_phase_adds_the_weighted_cross_entropy():
    model, batch = _model_and_batch()
    pred = model(batch, modes="true")
    torch.testing.assert_close(phase_loss(model, batch, "mse", 0.7), losses.mse_loss(pred, batch))
    want = losses.nll_loss(pred, batch) + 0.7 * _ce(pred, batch)
    torch.testing.assert_close(phase_loss(model, batch, "nll", 0.7), want)
    torch.testing.assert_close(phase_loss(model, batch, "nll", 0.0), losses.nll_loss(pred, batch))


def test_maneuvers_in_mse_adds_the_heads_cross_entropy_to_the_mse_phase_only():
    model, batch = _model_and_batch()
    pred = model(batch, modes="true")
    expected = losses.mse_loss(pred, batch) + 0.5 * _ce(pred, batch)
    torch.testing.assert_close(phase_loss(model, batch, "mse", 0.5, maneuvers_in_mse=True), expected)
    nll = phase_loss(model, batch, "nll", 0.5)
    assert torch.equal(phase_loss(model, batch, "nll", 0.5, maneuvers_in_mse=True), nll)


def test_a_model_without_heads_adds_no_cross_entropy():
    torch.manual_seed(0)
    model = create_model("csp", maneuvers=False, enc_dim=16, dec_dim=16)
    batch = random_batch(8, "cartesian", seed=2)
    pred = model(batch, modes="true")
    got = phase_loss(model, batch, "mse", 1.0, maneuvers_in_mse=True)
    torch.testing.assert_close(got, losses.mse_loss(pred, batch))


def test_epoch_order_is_a_permutation_and_a_pure_function_of_seed_and_epoch():
    idx = np.arange(100, 2100)
    a = epoch_order(idx, 4, 2)
    np.testing.assert_array_equal(np.sort(a), idx)
    np.testing.assert_array_equal(a, epoch_order(idx, 4, 2))
    assert not np.array_equal(a, epoch_order(idx, 4, 3))
    assert not np.array_equal(a, epoch_order(idx, 5, 2))
