"""Export: the plain-tensor wrapper equals the model; TorchScript and ONNX give the same outputs."""

from __future__ import annotations

import logging
import warnings

import pytest
import torch

from trajpool.data.synthetic import random_batch
from trajpool.errors import CheckpointError
from trajpool.export import (
    EXPORTER_LOGGERS,
    ExportWrapper,
    _quiet,
    example_inputs,
    export_checkpoint,
    export_model,
    input_names,
)
from trajpool.models import MODELS, create_model
from trajpool.models.checkpoint import model_state
from trajpool.models.zoo import PHYSICS_BASELINES
from trajpool.train.checkpoint import save_checkpoint

ATOL = 1e-5


def _model(name: str, maneuvers: bool | None = None) -> torch.nn.Module:
    torch.manual_seed(0)
    model = create_model(name, maneuvers=maneuvers) if name not in PHYSICS_BASELINES else create_model(name)
    if getattr(model, "trainable", True):
        f = model.input_dim
        model.set_normalization(torch.linspace(-1.0, 1.0, f), torch.linspace(2.0, 5.0, f))
    return model.eval()


def _inputs(batch, model=None) -> tuple[torch.Tensor, ...]:
    """The exported graph's inputs of ``batch`` (``model``: with the ego motion when it reads it)."""
    base = (batch.hist, batch.nbr_hist, batch.nbr_mask, batch.nbr_cell)
    if model is not None and input_names(model)[-1] == "ego_motion":
        return base + (torch.stack((batch.ego_speed, batch.ego_heading), dim=1),)
    return base


def _close(a, b) -> float:
    return max(float((x - y).abs().max()) for x, y in zip(a, b))


@pytest.mark.parametrize("name", MODELS.names())
def test_wrapper_equals_model_on_a_real_batch(name):
    model = _model(name, maneuvers=True if name not in PHYSICS_BASELINES else None)
    batch = random_batch(6, representation=model.representation, neighbourhood=model.neighbourhood, seed=3)
    with torch.no_grad():
        pred = model(batch, modes="all")
        got = ExportWrapper(model)(*_inputs(batch, model))
    assert got[0].shape == pred.mean.shape and got[2].shape == pred.log_weights.shape
    assert _close(got, (pred.mean, pred.scale_tril, pred.log_weights)) < ATOL
    if name not in PHYSICS_BASELINES:
        assert got[2].shape[1] == 9  # every maneuver combination


@pytest.mark.parametrize("name", MODELS.names())
def test_torchscript_matches_pytorch(name, tmp_path):
    model = _model(name, maneuvers=True if name not in PHYSICS_BASELINES else None)
    path = export_model(model, "torchscript", tmp_path / f"{name}.pt")
    loaded = torch.jit.load(str(path))
    wrapper = ExportWrapper(model)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for b, k, seed in ((3, 9, 1), (1, 1, 2), (2, 0, 3)):  # other shapes than the trace example
            inputs = example_inputs(model, batch=b, neighbours=k, seed=seed)
            with torch.no_grad():
                assert _close(loaded(*inputs), wrapper(*inputs)) < ATOL
        batch = random_batch(5, representation=model.representation, neighbourhood=model.neighbourhood, seed=7)
        with torch.no_grad():
            assert _close(loaded(*_inputs(batch, model)), wrapper(*_inputs(batch, model))) < ATOL


@pytest.mark.parametrize("name", ["csp", "polar_vr"])
def test_onnx_matches_pytorch(name, tmp_path, caplog, capfd):
    ort = pytest.importorskip("onnxruntime")
    model = _model(name, maneuvers=True)
    with caplog.at_level(logging.INFO):
        path = export_model(model, "onnx", tmp_path / f"{name}.onnx")
    # quiet: not one of the exporter's ~1,600 log lines (verbose=True lets them through)
    assert not [r for r in caplog.records if r.name.startswith(EXPORTER_LOGGERS)]
    assert capfd.readouterr().err == ""
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["hist", "nbr_hist", "nbr_mask", "nbr_cell"]
    wrapper = ExportWrapper(model)
    for batch in (random_batch(7, representation=model.representation, neighbourhood=model.neighbourhood, seed=11),
                  random_batch(2, representation=model.representation, neighbourhood=model.neighbourhood,
                               max_neighbours=3, seed=12)):
        inputs = _inputs(batch)
        got = session.run(None, {n: t.numpy() for n, t in zip(("hist", "nbr_hist", "nbr_mask", "nbr_cell"), inputs)})
        with torch.no_grad():
            ref = wrapper(*inputs)
        assert _close([torch.from_numpy(g) for g in got], ref) < ATOL


def test_the_exporters_loggers_are_quiet_inside_and_as_before_after():
    named = logging.getLogger("onnxscript.optimizer")
    before = [logging.getLogger(n).level for n in EXPORTER_LOGGERS]
    with _quiet(EXPORTER_LOGGERS):
        assert not named.isEnabledFor(logging.WARNING) and named.isEnabledFor(logging.ERROR)
    assert [logging.getLogger(n).level for n in EXPORTER_LOGGERS] == before


def test_export_checkpoint_and_refusals(tmp_path):
    model = _model("polar_vr")
    ckpt = tmp_path / "run" / "best.pt"
    ckpt.parent.mkdir()
    save_checkpoint(ckpt, {"model": model_state(model), "feature_config": {"representation": "polar_vr"}})
    out = export_checkpoint(tmp_path / "run", "torchscript")
    assert out == tmp_path / "run" / "polar_vr.pt" and out.exists()
    with pytest.raises(Exception, match="unknown export format"):
        export_checkpoint(ckpt, "tflite")
    save_checkpoint(ckpt, {"model": model_state(model), "feature_config": {"representation": "cartesian"}})
    with pytest.raises(CheckpointError, match="cartesian'? features"):
        export_checkpoint(ckpt, "torchscript")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError):
        export_checkpoint(tmp_path / "junk.pt", "torchscript")


def test_cli_export_torchscript(tmp_path, capsys):
    from trajpool.cli import main

    model = _model("csp", maneuvers=True)
    run = tmp_path / "run"
    run.mkdir()
    save_checkpoint(run / "best.pt", {"model": model_state(model), "feature_config": {"representation": "cartesian"}})
    assert main(["export", str(run), "--format", "torchscript", "--out", str(tmp_path / "m.pt")]) == 0
    assert "hist, nbr_hist, nbr_mask, nbr_cell" in capsys.readouterr().out
    loaded = torch.jit.load(str(tmp_path / "m.pt"))
    batch = random_batch(4, representation="cartesian", neighbourhood="grid", seed=5)
    with torch.no_grad():
        pred = model(batch, modes="all")
        assert _close(loaded(*_inputs(batch)), (pred.mean, pred.scale_tril, pred.log_weights)) < ATOL
    assert main(["export", str(tmp_path / "nope"), "--format", "onnx"]) == 2  # one-line error, exit 2


def _moving(batch):
    """``batch`` with Cartesian histories in the moving frame (``FeatureConfig.frame="moving"``)."""
    from dataclasses import replace

    tau = (torch.arange(16, dtype=torch.float32) - 15) * 0.2
    shift = torch.zeros(batch.hist.shape[0], 16, 2)
    shift[..., 1] = (batch.ego_speed * torch.sin(batch.ego_heading))[:, None] * tau
    nbr_shift = shift[:, None] * batch.nbr_mask[..., None, None]
    return replace(batch, hist=batch.hist - shift, nbr_hist=batch.nbr_hist - nbr_shift)


@pytest.mark.parametrize("name,kwargs,frame", [
    ("polar_vr", {"anchor": "speed", "lane_context": True}, "fixed"),  # the demo's recipe
    ("polar_vr", {"anchor": "speed", "lane_context": True, "output_space": "cartesian"}, "fixed"),
    ("csp", {"anchor": "speed"}, "moving"),
])
def test_models_that_read_the_ego_motion_take_it_as_an_input(name, kwargs, frame, tmp_path):
    """The speed anchor needs the ego's speed and heading at t: the export takes them as ``ego_motion``
    and equals the model (without them it would predict as if the ego stood still)."""
    torch.manual_seed(0)
    model = create_model(name, maneuvers=True, **kwargs).eval()
    assert input_names(model)[-1] == "ego_motion"
    batch = random_batch(6, representation=model.representation, neighbourhood=model.neighbourhood, seed=4)
    batch = _moving(batch) if frame == "moving" else batch
    motion = torch.stack((batch.ego_speed, batch.ego_heading), dim=1)
    extra = (batch.ego_context,) if kwargs.get("lane_context") else ()
    if extra and extra[0] is None:
        from dataclasses import replace

        batch = replace(batch, ego_context=torch.rand(6, 9))
        extra = (batch.ego_context,)
    inputs = _inputs(batch) + extra + (motion,)
    with torch.no_grad():
        pred = model(batch, modes="all")
        wrapper = ExportWrapper(model, frame=frame)
        assert _close(wrapper(*inputs), (pred.mean, pred.scale_tril, pred.log_weights)) < ATOL
        still = inputs[:-1] + (torch.stack((torch.zeros(6), batch.ego_heading), 1),)
        assert _close(wrapper(*still), (pred.mean, pred.scale_tril, pred.log_weights)) > 1e-2  # the motion matters
    with pytest.raises(TypeError, match="ego_motion"):
        wrapper(*inputs[:-1])
    path = export_model(model, "torchscript", tmp_path / "m.pt", frame=frame)
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        # positions reach ~100 m with the anchors: float32's relative precision, not ATOL's absolute 1e-5
        assert _close(torch.jit.load(str(path))(*inputs), (pred.mean, pred.scale_tril, pred.log_weights)) < 1e-4


def test_models_that_do_not_read_the_motion_keep_their_inputs():
    assert "ego_motion" not in input_names(create_model("polar_vr"))
    assert "ego_motion" not in input_names(create_model("csp"))
    assert "ego_motion" not in input_names(create_model("cv"))
    assert "ego_motion" not in input_names(create_model("csp"), "moving")


@pytest.mark.parametrize("frame", ["fixed", "moving"])
def test_a_baseline_reading_hist_xy_exports_from_the_history_features(frame):
    """The constant-velocity baseline reads the fixed-frame ``hist_xy``, which the wrapper recovers from
    the history features: as they are in the fixed frame, through ``features.frames.from_moving`` with
    the ego's speed (then an input) in the moving frame."""
    model = create_model("cv").eval()
    batch = random_batch(5, representation="cartesian", neighbourhood="distance", seed=6)
    with torch.no_grad():
        pred = model(batch, modes="all")
        want = (pred.mean, pred.scale_tril, pred.log_weights)
        if frame == "fixed":
            assert input_names(model) == ("hist", "nbr_hist", "nbr_mask", "nbr_cell")
            assert _close(ExportWrapper(model)(*_inputs(batch)), want) < 1e-4
        else:
            assert input_names(model, "moving")[-1] == "ego_motion"
            motion = torch.stack((batch.ego_speed, batch.ego_heading), dim=1)
            assert _close(ExportWrapper(model, frame="moving")(*_inputs(_moving(batch)), motion), want) < 1e-4


def test_onnx_of_the_recipe_takes_the_ego_motion(tmp_path):
    """The recipe's Polar-Vr (speed anchor, lane context) as ONNX: six inputs, the same outputs."""
    ort = pytest.importorskip("onnxruntime")
    torch.manual_seed(0)
    model = create_model("polar_vr", maneuvers=True, anchor="speed", lane_context=True).eval()
    path = export_model(model, "onnx", tmp_path / "recipe.onnx")
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    names = [i.name for i in session.get_inputs()]
    assert names == ["hist", "nbr_hist", "nbr_mask", "nbr_cell", "ego_context", "ego_motion"]
    inputs = example_inputs(model, batch=3, neighbours=2, seed=5)
    got = session.run(None, {n: t.numpy() for n, t in zip(names, inputs)})
    with torch.no_grad():
        ref = ExportWrapper(model)(*inputs)
    assert _close([torch.from_numpy(g) for g in got], ref) < 1e-4
