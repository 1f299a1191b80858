"""Checkpoints: round trip (weights, config, normalisation), strict refusal of mismatches, safe loading
(weights only, no code-carrying pickle) and incompatible run checkpoints refused by loaders and commands."""

import json
import os
import re
from dataclasses import asdict
from pathlib import Path

import pytest
import torch

from trajpool.cli import main
from trajpool.data.batch import FeatureConfig
from trajpool.data.synthetic import random_batch
from trajpool.errors import CheckpointError
from trajpool.models import MODELS, create_model
from trajpool.models.checkpoint import load_model, model_from_state, model_state, save_model
from trajpool.models.normalization import feature_stats
from trajpool.models.zoo import PHYSICS_BASELINES
from trajpool.removed import LAST_COMMIT
from trajpool.train.checkpoint import load_checkpoint, save_checkpoint


@pytest.mark.parametrize("name", MODELS.names())
def test_round_trip_restores_outputs_config_and_normalisation(tmp_path, name):
    kw = {"maneuvers": True} if name not in PHYSICS_BASELINES else {}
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


# ---- loading is safe, incompatible checkpoints are refused with a clear message -----------------------------
# - every ``torch.load`` in the package passes ``weights_only=True`` and every ``np.load``
#   ``allow_pickle=False`` (a source scan, so a new call site cannot slip in);
# - a pickle that would run code when unpickled (``os.mkdir`` on load) is refused by every loader and
#   the code never runs;
# - a checkpoint from a newer format version, one whose representation does not match its model, one
#   whose feature settings do not fit the model's input, and a truncated file are refused by
#   ``evaluate``, ``predict`` and ``report`` (as ``trajpool`` commands: exit code 2, one line naming
#   the file), never a traceback.

SRC = Path(__file__).resolve().parents[1] / "src" / "trajpool"
SMALL = {"embed_dim": 8, "enc_dim": 16, "dyn_dim": 8, "dec_dim": 16}


def test_every_load_in_the_package_is_weights_only():
    calls = []
    for f in SRC.rglob("*.py"):
        text = f.read_text()
        for m in re.finditer(r"torch\.load\(", text):
            end = text.find(")", m.end())
            args = text[m.end():text.find("\n\n", m.end())]
            line = text[text.rfind("\n", 0, m.start()) + 1:m.start()]
            if "``" not in line and '"""' not in line:  # a call, not a docstring's mention
                calls.append(f.name)
            assert "weights_only=True" in args.split(")")[0] + text[m.end():end + 1], \
                f"{f}: torch.load without weights_only=True"
        for m in re.finditer(r"np\.load\(([^)]*)\)", text):
            assert "allow_pickle=False" in m.group(1), f"{f}: np.load without allow_pickle=False"
        assert not re.search(r"^\s*import (c?pickle|dill|joblib)\b", text, re.M), f"{f} imports a pickler"
        assert "torch.jit.load" not in text, f"{f}: TorchScript archives can carry code"
    assert "io.py" in calls  # the one loader (trajpool.io.load_torch) is really scanned


def _run_state(model: torch.nn.Module, **feature) -> dict:
    fc = FeatureConfig(representation=model.representation, neighbourhood=model.neighbourhood, **feature)
    return {"model": model_state(model), "optimizer": {}, "epoch": 1, "step": 1, "feature_config": asdict(fc),
            "config": {"model": model.name}}


class _Evil:
    """Unpickling this calls os.mkdir(marker): what an arbitrary pickle could do."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.mkdir, (self.marker,))


@pytest.fixture()
def run_dir(tmp_path: Path) -> Path:
    m = create_model("vlstm", **SMALL)
    run = tmp_path / "run"
    run.mkdir()
    save_checkpoint(run / "best.pt", _run_state(m))
    return run


def test_a_good_checkpoint_loads(run_dir: Path):
    from trajpool.predict import load_inference_model

    model, features, file = load_inference_model(run_dir)
    assert model.name == "vlstm" and features["representation"] == "cartesian" and file == run_dir / "best.pt"
    assert load_model(run_dir / "best.pt").name == "vlstm"


def _loaders():
    from trajpool.predict import load_inference_model

    return {"load_checkpoint": load_checkpoint, "load_model": load_model, "load_inference_model": load_inference_model}


@pytest.mark.parametrize("loader", ["load_checkpoint", "load_model", "load_inference_model"])
def test_a_code_carrying_pickle_is_refused_and_never_runs(tmp_path: Path, loader: str):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    m = create_model("vlstm", **SMALL)
    torch.save({"format": "trajpool-run", "format_version": 1, "model": model_state(m), "x": _Evil(marker)}, path)
    with pytest.raises(CheckpointError) as info:
        _loaders()[loader](path)
    assert str(path) in str(info.value)
    assert not marker.exists(), "unpickling ran code"


def _cli(argv: list[str], capsys) -> tuple[int, str]:
    code = main(argv)
    err = capsys.readouterr().err.strip()
    return code, err


def _commands(target: Path, data: Path, tmp: Path) -> dict[str, list[str]]:
    tracks = tmp / "tracks.txt"
    if not tracks.exists():
        from train_data import make_tracks
        from trajpool.constants import FT
        from trajpool.data.readers.ngsim_text import NGSIM_COLUMNS
        from trajpool.data.writers import write_ngsim_text

        t = make_tracks(per_lane=2, frames=80)
        n = len(t)
        cols = {c: torch.zeros(n).numpy() for c in NGSIM_COLUMNS}
        cols.update(Vehicle_ID=t.vehicle, Frame_ID=t.frame, Local_X=t.x / FT, Local_Y=t.y / FT, v_Vel=t.speed / FT,
                    v_Acc=t.accel / FT, v_Length=t.length / FT, v_Width=t.width / FT, v_Class=t.vclass, Lane_ID=t.lane)
        write_ngsim_text(tracks, cols)
    return {
        "evaluate": ["evaluate", str(target), "--data", str(data)],
        "predict": ["predict", str(target), "--tracks", str(tracks), "--location", "us101",
                    "--out", str(tmp / "pred.json")],
        "report": ["report", str(target.parent if target.is_file() else target), "--data", str(data),
                   "--out", str(tmp / "report")],
    }


def _assert_refused(code: int, err: str, *needles: str) -> None:
    assert code == 2, err
    assert "Traceback" not in err
    last = err.splitlines()[-1]
    for n in needles:
        assert n in last, (n, last)


def _bad_checkpoints(tmp: Path) -> dict[str, tuple[Path, tuple[str, ...]]]:
    """name → (run folder holding a bad best.pt, words the error must contain)."""
    out = {}

    def put(name: str, state: dict | bytes, *needles: str) -> None:
        run = tmp / name
        run.mkdir()
        if isinstance(state, bytes):
            (run / "best.pt").write_bytes(state)
        else:
            save_checkpoint(run / "best.pt", state)
        out[name] = (run, needles)

    m = create_model("vlstm", **SMALL)
    s = _run_state(m)
    s["model"]["format_version"] = 99
    put("newer_model_format", s, "version", "99")
    s = _run_state(m)
    put("newer_run_format", {**s, "format_version": 7}, "newer")
    s = _run_state(m)
    s["model"]["representation"] = "polar"  # a polar checkpoint claimed by a Cartesian model
    put("model_representation", s, "representation")
    s = _run_state(m)
    s["feature_config"]["representation"] = "polar_vr"  # trained on other features than the model takes
    put("feature_representation", s, "polar_vr")
    s = _run_state(m)
    s["model"]["state_dict"] = {k: v for k, v in list(s["model"]["state_dict"].items())[1:]}
    put("missing_weights", s, "missing")
    s = _run_state(m)
    s["model"]["config"]["maneuver_hidden"] = 24  # a model built with an option since removed
    put("removed_model_option", s, "maneuver_hidden=24", "removed", LAST_COMMIT)
    s = _run_state(m)
    s["feature_config"]["vr"] = "range_rate"  # trained on features of a removed option
    put("removed_feature_option", s, "vr='range_rate'", "removed", LAST_COMMIT)
    good = tmp / "good.pt"
    save_checkpoint(good, _run_state(m))
    data = good.read_bytes()
    put("truncated", data[: len(data) // 2], "best.pt")
    return out


def test_incompatible_checkpoints_are_refused_by_loaders(tmp_path: Path):
    from trajpool.predict import load_inference_model

    for name, (run, needles) in _bad_checkpoints(tmp_path).items():
        with pytest.raises(CheckpointError) as info:
            load_inference_model(run)
        msg = str(info.value)
        assert str(run / "best.pt") in msg or name in ("model_representation",), (name, msg)
        for n in needles:
            assert n in msg, (name, n, msg)


@pytest.mark.parametrize("command", ["evaluate", "predict", "report"])
def test_incompatible_checkpoints_are_refused_by_commands(tmp_path: Path, small_dataset: Path, capsys, command: str):
    bad = _bad_checkpoints(tmp_path)
    for run, needles in bad.values():
        argv = _commands(run, small_dataset, tmp_path)[command]
        code, err = _cli(argv, capsys)
        _assert_refused(code, err, *needles)


def test_model_from_state_is_strict():
    m = create_model("vlstm", **SMALL)
    s = model_state(m)
    s["state_dict"] = dict(s["state_dict"], extra=torch.zeros(1))
    with pytest.raises(CheckpointError, match="unexpected keys: extra"):
        model_from_state(s)
    s = model_state(m)
    k = next(iter(s["state_dict"]))
    s["state_dict"][k] = torch.zeros(3, 3, 3)
    with pytest.raises(CheckpointError, match="shape"):
        model_from_state(s)
    with pytest.raises(CheckpointError, match="unknown model"):
        model_from_state({**model_state(m), "name": "transformer9000"})


def test_a_model_state_of_before_the_pruning_loads():
    """A model's config as the last commit with the removed options stored it: every one at its
    neutral value, plus the representation; it rebuilds the same architecture."""
    m = create_model("polar_vr", maneuvers=True, **SMALL)
    state = model_state(m)
    state["config"] = {**{k: v for k, v in state["config"].items() if v is not None}, "representation": "polar_vr",
                       "angle_encoding": "raw", "output_scale": None, "maneuver_hidden": 0, "ego_input": "native"}
    loaded = model_from_state(state)
    assert loaded.config == m.config and loaded.state_dict().keys() == m.state_dict().keys()
