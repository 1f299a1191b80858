"""anchor="speed": the network output is a correction to the extrapolation of the recorded speed at t."""

import math
from dataclasses import replace

import pytest
import torch

from trajpool.data.synthetic import random_batch
from trajpool.models import create_model


def _zero_output(model):
    with torch.no_grad():
        model.out.weight.zero_()
        model.out.bias.zero_()
    return model


def test_anchor_is_recorded_and_validated():
    assert create_model("csp", anchor="speed").config.anchor == "speed"
    assert create_model("csp").config.anchor == "none"
    with pytest.raises(ValueError, match="model_args.anchor: 'kalman' is not one of"):
        create_model("csp", anchor="kalman")


def test_paper_parameterisation_ignores_the_history_velocity():
    """With anchor="none" and a zero output layer the mean is the fixed offset, whatever the history."""
    pred = _zero_output(create_model("polar"))(random_batch(4, "polar", "distance", seed=1))
    torch.testing.assert_close(pred.mean[..., 0], torch.zeros_like(pred.mean[..., 0]))


@pytest.mark.parametrize("name", ["csp", "sgan", "polar", "polar_vr"])
def test_speed_anchor_extrapolates_the_recorded_speed_along_the_heading(name):
    """anchor="speed": a zero output layer predicts v(t)·τ·(cos θ, sin θ) (hand-computed), whatever the
    history's positions say; Polar-Vr's Vr of a constant-speed ego is 0."""
    model = _zero_output(create_model(name, anchor="speed", maneuvers=True))
    batch = random_batch(3, model.representation, model.neighbourhood, seed=2)
    batch = replace(batch, ego_speed=torch.tensor([0.0, 10.0, 25.0]),
                    ego_heading=torch.tensor([math.pi / 2, math.pi / 2 + 0.1, math.pi / 2 - 0.05]))
    tau = torch.arange(1, 26) * 0.2
    for modes in ("true", "all"):
        pred = model(batch, modes=modes)
        for b, (v, h) in enumerate(((0.0, math.pi / 2), (10.0, math.pi / 2 + 0.1), (25.0, math.pi / 2 - 0.05))):
            expected = torch.stack((v * tau * math.cos(h), v * tau * math.sin(h)), -1)
            for m in range(pred.num_modes):
                torch.testing.assert_close(pred.mean_xy[b, m], expected, atol=2e-3, rtol=1e-4)
        if model.output_dim == 3:
            assert torch.all(pred.mean[..., 2] == 0)
