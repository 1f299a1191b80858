"""output_space="cartesian": the polar models keep their polar inputs and pooling but predict the
mixture in Cartesian metres about O."""

import math
from dataclasses import replace

import pytest
import torch
from torch.distributions import Categorical, MixtureSameFamily, MultivariateNormal

from trajpool.data.synthetic import random_batch
from trajpool.models import create_model, losses
from trajpool.models.checkpoint import model_from_state, model_state

pytestmark = pytest.mark.usefixtures("one_thread")


def _zero_output(model: torch.nn.Module) -> torch.nn.Module:
    """The last layer set to 0: the means are the anchor, the σ's the output scale, ρ = 0."""
    with torch.no_grad():
        model.out.weight.zero_()
        model.out.bias.zero_()
    return model.eval()


@pytest.mark.parametrize("name", ["polar", "polar_vr"])
def test_the_prediction_is_in_metres_and_starts_at_the_speed_anchor(name):
    """With a zero last layer the Cartesian output is exactly the speed extrapolation along the heading
    in metres, the same point the native (r, φ) output gives once converted; only the space differs."""
    batch = random_batch(5, "polar_vr" if name == "polar_vr" else "polar", "distance", seed=0)
    cart = _zero_output(create_model(name, maneuvers=True, anchor="speed", output_space="cartesian"))
    native = _zero_output(create_model(name, maneuvers=True, anchor="speed"))
    with torch.no_grad():
        pred = cart(batch, modes="all")
        ref = native(batch, modes="all")
    assert cart.output_dim == 2 and pred.representation == "cartesian" and pred.mean.shape == (5, 9, 25, 2)
    t = torch.arange(1, 26, dtype=torch.float32) * 0.2
    h = batch.ego_heading.view(-1, 1)
    want = torch.stack((torch.cos(h), torch.sin(h)), -1) * (batch.ego_speed.view(-1, 1) * t).unsqueeze(-1)
    torch.testing.assert_close(pred.mean, want.unsqueeze(1).expand(-1, 9, -1, -1), atol=1e-5, rtol=0)
    torch.testing.assert_close(pred.mean_xy, ref.mean_xy, atol=1e-4, rtol=1e-5)
    # σ = exp(0) · scale: 1 m lateral, 10 m longitudinal, uncorrelated
    torch.testing.assert_close(pred.covariance[0, 0, 0], torch.diag(torch.tensor([1.0, 100.0])))


def test_the_losses_are_in_metres_against_torch_distributions():
    """NLL of the mixture against torch.distributions on the Cartesian target; the model-space MSE is
    the Cartesian one; the evaluation's per-step NLL needs no Jacobian."""
    torch.manual_seed(0)
    model = create_model("polar_vr", maneuvers=True, anchor="speed", output_space="cartesian").eval()
    batch = random_batch(6, "polar_vr", "distance", seed=1)
    mask = batch.fut_mask.clone()
    mask[0, 20:] = False  # a track that ends before t + 5 s
    batch = replace(batch, fut_mask=mask)
    with torch.no_grad():
        pred = model(batch, modes="all")
        got = losses.nll_loss(pred, batch)
        per_step = losses.nll_xy(pred, batch)
    mix = MixtureSameFamily(Categorical(logits=pred.log_weights.unsqueeze(2).expand(-1, -1, 25).transpose(1, 2)),
                            MultivariateNormal(pred.mean.transpose(1, 2), scale_tril=pred.scale_tril.transpose(1, 2)))
    want = -mix.log_prob(batch.fut_xy)  # (B, 25)
    torch.testing.assert_close(got, want[mask].mean(), atol=1e-4, rtol=1e-5)
    torch.testing.assert_close(per_step[mask], want[mask], atol=1e-4, rtol=1e-5)
    assert per_step[~mask].isnan().all()
    with torch.no_grad():
        one = model(batch, modes="true")
    sq = ((one.mean[:, 0] - batch.fut_xy) ** 2).sum(-1) / 2
    torch.testing.assert_close(losses.mse_loss(one, batch), sq[mask].mean())


def test_it_trains_through_the_cpu_training_path():
    model = create_model("polar", maneuvers=True, output_space="cartesian")
    batch = random_batch(4, "polar", "distance", seed=2)
    loss = losses.nll_loss(model(batch, modes="true"), batch) + losses.mse_loss(model(batch), batch)
    loss.backward()
    assert torch.isfinite(loss)
    assert model.out.weight.grad is not None and model.out.weight.grad.abs().sum() > 0
    assert model.embed.weight.grad is not None and model.embed.weight.grad.abs().sum() > 0


def test_round_trip_refusals_and_old_configs():
    model = create_model("polar_vr", output_space="cartesian", anchor="speed")
    again = model_from_state(model_state(model))
    assert again.config.output_space == "cartesian" and again.output_representation == "cartesian"
    batch = random_batch(3, "polar_vr", "distance", seed=3)
    with torch.no_grad():
        torch.testing.assert_close(again(batch, modes="all").mean, model.eval()(batch, modes="all").mean)
    with pytest.raises(ValueError, match=r"model_args.output_space: 'polar' is not one of"):
        create_model("polar", output_space="polar")
    state = model_state(create_model("polar"))
    del state["config"]["output_space"]  # a checkpoint from before the option
    assert model_from_state(state).output_representation == "polar"
    # a Cartesian model predicts in metres already: the option changes nothing
    torch.manual_seed(0)
    plain = create_model("csp", anchor="speed").eval()
    torch.manual_seed(0)
    same = create_model("csp", anchor="speed", output_space="cartesian").eval()
    grid = random_batch(3, "cartesian", "grid", seed=4)
    with torch.no_grad():
        assert torch.equal(plain(grid, modes="all").mean, same(grid, modes="all").mean)


def test_the_heading_rotates_the_anchor_not_the_residual():
    """The residual is added in the fixed frame about O (like the Cartesian models): turning the
    heading by 0.1 rad turns the anchor only."""
    model = _zero_output(create_model("polar", output_space="cartesian", anchor="speed"))
    batch = random_batch(2, "polar", "distance", seed=5)
    turned = replace(batch, ego_heading=batch.ego_heading + 0.1)
    with torch.no_grad():
        a, b = model(batch).mean[:, 0, -1], model(turned).mean[:, 0, -1]
    ang = torch.atan2(b[:, 1], b[:, 0]) - torch.atan2(a[:, 1], a[:, 0])
    torch.testing.assert_close(ang, torch.full((2,), 0.1), atol=1e-5, rtol=0)
    torch.testing.assert_close(b.norm(dim=1), batch.ego_speed * 5.0, atol=1e-4, rtol=1e-5)
    assert math.isclose(float(model.out_offset.abs().sum()), 0.0)
