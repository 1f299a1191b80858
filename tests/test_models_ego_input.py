"""ego_input: the polar models see the ego's own history in metres, about O ("cartesian") or in the
moving frame ("moving")."""

import math
from dataclasses import replace

import pytest
import torch

from trajpool.data.synthetic import random_batch
from trajpool.models import create_model
from trajpool.models.checkpoint import model_from_state, model_state

pytestmark = pytest.mark.usefixtures("one_thread")


def test_ego_xy_is_the_moving_frame_by_hand():
    """y_j − v_y(t)·(t_j − t): a vehicle at 20 m/s along +y drifting 0.5 m/s left has y ≡ 0, x its drift;
    "cartesian" is the history about O as it is."""
    model = create_model("polar_vr", ego_input="moving")
    batch = random_batch(2, "polar_vr", "distance", seed=0)
    tau = torch.arange(-15, 1, dtype=torch.float32) * 0.2  # −3.0 … 0 s
    heading = torch.tensor([math.pi / 2, math.pi / 2 + 0.1])
    speed = torch.tensor([20.0, 10.0])
    v_y = speed * torch.sin(heading)
    hist_xy = torch.stack((-0.5 * tau.expand(2, -1), v_y[:, None] * tau), dim=-1)
    batch = replace(batch, hist_xy=hist_xy, ego_speed=speed, ego_heading=heading)
    xy = model.ego_xy(batch)
    torch.testing.assert_close(xy[..., 1], torch.zeros(2, 16), atol=1e-5, rtol=0)
    torch.testing.assert_close(xy[..., 0], -0.5 * tau.expand(2, -1))
    assert torch.equal(create_model("polar_vr", ego_input="cartesian").ego_xy(batch), hist_xy)
    lateral = create_model("polar_vr", ego_input="lateral").ego_xy(batch)  # (r, φ, Vr, x)
    assert lateral.shape == (2, 16, 4)
    assert torch.equal(lateral[..., :3], batch.hist) and torch.equal(lateral[..., 3], hist_xy[..., 0])


def test_the_ego_input_reaches_the_prediction_and_the_native_one_does_not_change():
    """With ego_input="cartesian" the prediction follows hist_xy; the paper's model ignores hist_xy."""
    torch.manual_seed(0)
    batch = random_batch(4, "polar", "distance", seed=1)
    moved = replace(batch, hist_xy=batch.hist_xy + torch.tensor([1.5, 0.0]))  # the ego's history 1.5 m right
    native = create_model("polar", maneuvers=True).eval()
    ego = create_model("polar", maneuvers=True, ego_input="cartesian").eval()
    with torch.no_grad():
        torch.testing.assert_close(native(batch, modes="all").mean, native(moved, modes="all").mean)
        assert not torch.allclose(ego(batch, modes="all").mean, ego(moved, modes="all").mean)


@pytest.mark.parametrize("name,ego_input", [("polar", "cartesian"), ("polar_vr", "moving"), ("polar", "lateral")])
def test_training_and_inference_paths_agree(name, ego_input):
    """The CPU training path (hand-written LSTM backward) and inference (oneDNN) give the same encoding."""
    model = create_model(name, maneuvers=True, ego_input=ego_input)
    batch = random_batch(5, model.representation, model.neighbourhood, seed=2)
    with torch.no_grad():
        want = model.encode(batch)
    got = model.encode(batch)  # grad enabled: the training path
    assert got.requires_grad
    torch.testing.assert_close(got.detach(), want, atol=1e-5, rtol=1e-4)
    got.sum().backward()
    assert model.ego_embed.weight.grad is not None and model.ego_embed.weight.grad.abs().sum() > 0


def test_normalisation_from_a_batch_and_the_round_trip():
    model = create_model("polar_vr", ego_input="moving")
    batch = random_batch(16, "polar_vr", "distance", seed=3)
    model.set_ego_normalization(batch)
    xy = model.ego_xy(batch).reshape(-1, 2)
    torch.testing.assert_close(model.ego_mean, xy.mean(0))
    torch.testing.assert_close(model.ego_std, xy.std(0, unbiased=False).clamp_min(1e-3))
    again = model_from_state(model_state(model))
    assert again.config["ego_input"] == "moving"
    torch.testing.assert_close(again.ego_std, model.ego_std)
    with torch.no_grad():
        torch.testing.assert_close(again(batch, modes="all").mean, model.eval()(batch, modes="all").mean)


def test_refused_where_it_means_nothing_and_old_configs_load():
    for ego_input in ("cartesian", "moving", "lateral"):
        with pytest.raises(ValueError, match="for the polar models"):
            create_model("csp", ego_input=ego_input)
    with pytest.raises(ValueError, match="unknown ego_input"):
        create_model("polar", ego_input="relative")
    state = model_state(create_model("polar_vr"))
    del state["config"]["ego_input"]  # a checkpoint from before the option
    assert model_from_state(state).ego_input == "native"
