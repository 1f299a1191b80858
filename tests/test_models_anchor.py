"""anchor="cv": the network output is a correction to the constant-velocity extrapolation."""

import pytest
import torch

from trajpool.data.synthetic import random_batch
from trajpool.models import create_model


@pytest.mark.parametrize("name", ["csp", "sgan", "polar", "polar_vr"])
@pytest.mark.parametrize("maneuvers", [False, True])
def test_zero_output_layer_predicts_constant_velocity(name, maneuvers):
    model = create_model(name, anchor="cv", maneuvers=maneuvers)
    cv = create_model("cv")
    with torch.no_grad():
        model.out.weight.zero_()
        model.out.bias.zero_()
    batch = random_batch(6, model.representation, model.neighbourhood, seed=3)
    expected = cv(batch).mean_xy[:, 0]  # (B, 25, 2) m
    for modes in ("true", "all"):
        pred = model(batch, modes=modes)
        for m in range(pred.num_modes):
            torch.testing.assert_close(pred.mean_xy[:, m], expected, atol=1e-3, rtol=1e-4)
        if model.output_dim == 3:
            assert torch.all(pred.mean[..., 2] == 0)  # Vr of a constant-velocity ego is 0


def test_anchor_is_recorded_and_validated():
    assert create_model("csp", anchor="cv").config["anchor"] == "cv"
    assert create_model("csp").config["anchor"] == "none"
    with pytest.raises(ValueError, match="unknown anchor"):
        create_model("csp", anchor="kalman")


def test_paper_parameterisation_ignores_the_history_velocity():
    """With anchor="none" and a zero output layer the mean is the fixed offset, whatever the history."""
    model = create_model("polar")
    with torch.no_grad():
        model.out.weight.zero_()
        model.out.bias.zero_()
    pred = model(random_batch(4, "polar", "distance", seed=1))
    torch.testing.assert_close(pred.mean[..., 0], torch.zeros_like(pred.mean[..., 0]))
