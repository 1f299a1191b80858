"""A run is opened in one place: ``trajpool.train.run.open_run`` (model, training config, feature settings,
checkpoint, summary, metrics), used by evaluate, benchmark, predict, report and export alike."""

from __future__ import annotations

import re
from dataclasses import asdict, replace
from pathlib import Path

import pytest
import torch

from trajpool.errors import CheckpointError, InputError
from trajpool.features import FeatureConfig
from trajpool.io import read_jsonl
from trajpool.models import create_model
from trajpool.models.checkpoint import load_model, model_state, save_model
from trajpool.models.config import ModelConfig
from trajpool.train.checkpoint import load_checkpoint, save_checkpoint
from trajpool.train.run import Run, open_run

SRC = Path(__file__).resolve().parents[1] / "src" / "trajpool"
TINY = {"embed_dim": 8, "enc_dim": 16, "dyn_dim": 8, "dec_dim": 16}


@pytest.fixture(scope="module")
def trained(small_dataset: Path, tmp_path_factory) -> Path:
    """A finished two-step polar run with feature options beyond the defaults."""
    from trajpool.train import load_train_config, train

    out = tmp_path_factory.mktemp("run") / "polar"
    cfg = load_train_config(None, [f"data={small_dataset}", "model=polar", f"out={out}", "batch_size=8",
                                   "stride=4", "mse_epochs=0", "nll_epochs=1", "max_steps=2", "norm_samples=64",
                                   "threads=1", "prefetch=false", "features.d_lat=4"])
    cfg = replace(cfg, model_args=ModelConfig(**TINY))
    return train(cfg)


def test_open_run_gives_everything_a_consumer_needs(trained: Path) -> None:
    run = open_run(trained)
    assert isinstance(run, Run) and run.checkpoint == trained / "best.pt" and run.folder == trained
    assert run.model.name == "polar" and not run.model.training  # eval mode
    want = FeatureConfig("polar", "distance", d_lat=4.0)
    assert run.features == want
    assert run.config["model"] == "polar" and run.config["features"] == asdict(want)  # the model's, recorded
    assert load_checkpoint(run.checkpoint)["feature_config"] == asdict(want)  # the checkpoint's key, unchanged
    assert run.summary is not None and run.summary["stop_reason"] == "max_steps"
    assert any(r.get("event") == "epoch" for r in run.metrics)
    assert run.training == {"phase": "nll", "nll_phase_ran": True, "stop_reason": "max_steps",
                            "epochs": run.summary["epochs"], "steps": 2, "best_epoch": run.summary["best_epoch"],
                            "seed": 0}
    assert open_run(trained, "last.pt").checkpoint == trained / "last.pt"
    assert open_run(trained / "best.pt").features == want  # a checkpoint file as well as its folder


def test_a_bare_model_file_opens(tmp_path: Path) -> None:
    model = create_model("polar_vr", **TINY)
    save_model(model, tmp_path / "m.pt")
    run = open_run(tmp_path / "m.pt")
    assert run.model.name == "polar_vr" and run.config == {} and run.summary is None and run.metrics == []
    assert run.features == FeatureConfig("polar_vr", "distance")
    assert run.training == dict.fromkeys(("phase", "nll_phase_ran", "stop_reason", "epochs", "steps",
                                          "best_epoch", "seed"))
    with pytest.raises(CheckpointError, match="not a trajpool run checkpoint"):
        load_checkpoint(tmp_path / "m.pt")  # the run-checkpoint loader reads its own format only


def _old_run(path: Path, model: torch.nn.Module, config: dict) -> Path:
    """A checkpoint as older trajpool wrote it: a flat train config and no feature_config."""
    path.mkdir()
    save_checkpoint(path / "best.pt", {"model": model_state(model), "optimizer": {}, "epoch": 1, "step": 1,
                                       "phase": "mse", "config": config})
    return path


def test_an_old_checkpoint_with_a_flat_config_opens(tmp_path: Path) -> None:
    model = create_model("polar", **TINY)
    run = open_run(_old_run(tmp_path / "old", model, {"model": "polar", "seed": 3, "angle_encoding": "raw",
                                                      "vr": "paper", "d_lat": 4.0, "d_lon": 27.432}))
    assert run.features == FeatureConfig("polar", "distance", d_lat=4.0)
    assert run.config["features"] == {"angle_encoding": "raw", "vr": "paper", "d_lat": 4.0, "d_lon": 27.432}
    assert run.training["phase"] == "mse" and run.training["seed"] == 3
    with pytest.raises(CheckpointError, match=r"bad/best.pt: features.angle_encoding='sincos'.*removed"):
        open_run(_old_run(tmp_path / "bad", model, {"model": "polar", "angle_encoding": "sincos"}))


def test_open_run_refuses_what_it_cannot_use(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="no such run folder"):
        open_run(tmp_path / "absent")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match="has no best.pt"):
        open_run(tmp_path / "empty")
    save_checkpoint(tmp_path / "nomodel.pt", {"epoch": 1})
    with pytest.raises(CheckpointError, match="nomodel.pt: checkpoint holds no model state"):
        open_run(tmp_path / "nomodel.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.pt: cannot read"):
        open_run(tmp_path / "junk.pt")


def test_load_model_still_reads_a_run_checkpoint(trained: Path) -> None:
    assert load_model(trained / "last.pt").name == "polar"


def test_read_jsonl(tmp_path: Path) -> None:
    assert read_jsonl(tmp_path / "absent.jsonl") == []
    (tmp_path / "m.jsonl").write_text('{"a": 1}\n\n[1, 2]\n{"b": 2}\n')
    assert read_jsonl(tmp_path / "m.jsonl") == [{"a": 1}, {"b": 2}]
    (tmp_path / "bad.jsonl").write_text('{"a": 1}\nnot json\n')
    with pytest.raises(InputError, match="bad.jsonl, line 2"):
        read_jsonl(tmp_path / "bad.jsonl")


def test_runs_are_loaded_in_one_place() -> None:
    """No consumer reads checkpoints, rebuilds models or reads JSON lines on its own."""
    consumers = [SRC / "predict.py", SRC / "export.py", *sorted((SRC / "benchmark").glob("*.py")),
                 SRC / "commands" / "evaluate.py", SRC / "report" / "build.py",
                 SRC.parents[1] / "scripts" / "heading_effect.py"]
    for path in consumers:
        text = path.read_text()
        for call in ("load_checkpoint(", "model_from_state(", "check_features(", "json.loads(line"):
            assert call not in text, f"{path.name} calls {call}: open runs with trajpool.train.run.open_run"
    sources = {p: p.read_text() for p in SRC.rglob("*.py")}
    assert [p.name for p, t in sources.items() if re.search(r"^def _?read_jsonl\(", t, re.M)] == ["io.py"]
    assert [p.name for p, t in sources.items() if re.search(r"torch\.load\(path", t)] == ["io.py"]
