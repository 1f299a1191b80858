"""Checkpoints: round trip (weights, config, normalisation) and strict refusal of mismatches."""

import json

import pytest
import torch

from trajpool.cli import main
from trajpool.data.synthetic import random_batch
from trajpool.errors import CheckpointError
from trajpool.models import MODELS, create_model
from trajpool.models.checkpoint import load_model, model_from_state, model_state, save_model
from trajpool.models.normalization import feature_stats


@pytest.mark.parametrize("name", MODELS.names())
def test_round_trip_restores_outputs_config_and_normalisation(tmp_path, name):
    kw = {"maneuvers": True} if name not in ("cv", "cv_raw") else {}
    model = create_model(name, **kw)
    batch = random_batch(4, model.representation, model.neighbourhood, seed=2)
    if model.trainable:
        model.set_normalization(*feature_stats(batch))
    model.eval()
    save_model(model, tmp_path / "m.pt")
    raw = torch.load(tmp_path / "m.pt", weights_only=True)  # plain tensors / Python types only
    assert raw["name"] == name and raw["representation"] == model.representation
    assert raw["trajpool_version"] and raw["neighbourhood"] == model.neighbourhood
    loaded = load_model(tmp_path / "m.pt")
    assert loaded.config == model.config
    assert torch.equal(loaded.in_mean, model.in_mean) and torch.equal(loaded.in_std, model.in_std)
    with torch.no_grad():
        a, b = model(batch, modes="all"), loaded(batch, modes="all")
    assert torch.equal(a.mean, b.mean) and torch.equal(a.log_weights, b.log_weights)
    # a training checkpoint holding the model under "model" loads too
    torch.save({"model": model_state(model), "step": 3}, tmp_path / "best.pt")
    assert load_model(tmp_path / "best.pt").name == name


def test_mismatched_checkpoints_are_refused_with_a_clear_message(tmp_path):
    state = model_state(create_model("slstm"))
    bad_name = {**state, "name": "transformer"}
    with pytest.raises(CheckpointError, match="unknown model 'transformer'"):
        model_from_state(bad_name)
    with pytest.raises(CheckpointError, match="representation 'polar'"):
        model_from_state({**state, "representation": "polar"})
    with pytest.raises(CheckpointError, match="newer"):
        model_from_state({**state, "format_version": 99})
    missing = {**state, "state_dict": {k: v for k, v in state["state_dict"].items() if k != "out.bias"}}
    with pytest.raises(CheckpointError, match="missing keys: out.bias"):
        model_from_state(missing)
    # weights of the FC-per-cell variant into a config without it: unexpected keys
    no_fc = {**state, "config": {**state["config"], "cell_fc": False}}
    with pytest.raises(CheckpointError, match="unexpected keys: pooling.cell_fc.bias, pooling.cell_fc.weight"):
        model_from_state(no_fc)
    wider = {**state, "config": {**state["config"], "dec_dim": 64}}
    with pytest.raises(CheckpointError, match="shape of"):
        model_from_state(wider)
    with pytest.raises(CheckpointError, match="config does not fit"):
        model_from_state({**state, "config": {**state["config"], "bogus": 1}})
    with pytest.raises(CheckpointError, match="not a trajpool model"):
        model_from_state({"state_dict": {}})
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.pt: cannot read"):
        load_model(tmp_path / "junk.pt")
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_model(tmp_path / "absent.pt")


def test_models_command_lists_every_model_as_json(capsys):
    assert main(["models", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == MODELS.names()
    by_name = {r["name"]: r for r in rows}
    assert set(by_name["csp"]) == {"name", "parameters", "input", "output_dim"}
    assert by_name["cv"]["parameters"] == 0 and by_name["csp"]["parameters"] > 100_000
    assert by_name["polar_vr"]["input"] == "polar_vr" and by_name["polar_vr"]["output_dim"] == 3
    assert by_name["polar"]["input"] == "polar" and by_name["sgan"]["output_dim"] == 2
    assert by_name["csp"]["parameters"] == sum(p.numel() for p in create_model("csp").parameters())
    assert main(["models"]) == 0
    assert "polar_vr" in capsys.readouterr().out
