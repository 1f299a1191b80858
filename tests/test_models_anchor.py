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


def test_anchor_uses_the_filtered_velocity_of_cv_not_the_two_point_rule():
    """On a noisy straight history the anchor is ``cv``'s (Kalman) extrapolation, metres away at 5 s
    from what the last two raw points say."""
    from dataclasses import replace

    model = create_model("csp", anchor="cv")
    batch = random_batch(8, "cartesian", "grid", seed=5)
    tau = (torch.arange(16) - 15) * 0.2
    noise = torch.randn(8, 16, 2, generator=torch.Generator().manual_seed(0)) * 0.05
    batch = replace(batch, hist_xy=torch.stack((0.3 * tau, 25.0 * tau), -1).expand(8, -1, -1) + noise)
    offset = model.output_offset(batch)  # (B, 25, 2) m
    torch.testing.assert_close(offset, create_model("cv")(batch).mean[:, 0])
    raw = create_model("cv_raw")(batch).mean[:, 0]
    assert (offset[:, -1] - raw[:, -1]).norm(dim=-1).mean() > 0.5
    assert "cv_weights" not in model.state_dict()  # old checkpoints still load strictly


@pytest.mark.parametrize("name", ["csp", "polar_vr"])
def test_speed_anchor_extrapolates_the_recorded_speed_along_the_heading(name):
    """anchor="speed": a zero output layer predicts v(t)·τ·(cos θ, sin θ) (hand-computed), whatever the
    history's positions say."""
    import math
    from dataclasses import replace

    model = create_model(name, anchor="speed", maneuvers=True)
    with torch.no_grad():
        model.out.weight.zero_()
        model.out.bias.zero_()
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
    assert create_model(name, anchor="speed").config["anchor"] == "speed"
