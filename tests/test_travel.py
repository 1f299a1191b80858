"""Run and benchmark folders that travel: the dataset is recorded relative to the folder (its absolute
path beside it), so a benchmark folder moved with its dataset evaluates, reports, predicts and is
reused exactly as before, from any working directory; a run moved alone still finds the original."""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path

import numpy as np

from train_data import make_dataset, make_tracks
from trajpool.cli import main as cli_main

TINY = ["--epochs", "1", "--max-steps", "3", "--stride", "5", "--eval-stride", "4", "--threads", "1",
        "--bootstrap", "20", "batch_size=32", "model_args.enc_dim=16", "model_args.dec_dim=16"]
PATHS = ("checkpoint", "data", "ensemble", "errors_file")  # what an evaluation says about where things are


def _evaluate(run: Path, data: Path, capsys) -> dict:
    capsys.readouterr()
    assert cli_main(["evaluate", str(run), "--data", str(data), "--stride", "4", "--bootstrap", "20", "--json"]) == 0
    return {k: v for k, v in json.loads(capsys.readouterr().out).items() if k not in PATHS}


def test_a_benchmark_folder_moved_with_its_dataset_works_as_before(tmp_path: Path, monkeypatch, capsys) -> None:
    from trajpool.predict import Predictor

    start, elsewhere = tmp_path / "start", tmp_path / "elsewhere"
    start.mkdir()
    monkeypatch.chdir(start)  # relative paths, as a user types them
    make_dataset(Path("work/ds"))
    argv = ["benchmark", "--data", "work/ds", "--out", "work/bench", "--models", "slstm,cv", *TINY]
    assert cli_main(argv) == 0
    run = Path("work/bench/runs/slstm")
    record = json.loads((run / "config.json").read_text())
    assert record["train"]["data"] == "../../../ds" and record["data_absolute"] == str(start / "work" / "ds")
    assert tomllib.loads((run / "config.toml").read_text())["data"] == "../../../ds"
    assert json.loads(Path("work/bench/benchmark.json").read_text())["paths"]["data"] == "../ds"
    assert json.loads(Path("work/bench/results/slstm.json").read_text())["paths"]["checkpoints"] == \
        ["runs/slstm/best.pt"]
    before = _evaluate(run, Path("work/ds"), capsys)
    tracks = make_tracks(seed=5)
    predicted = Predictor.from_checkpoint(run).predict(tracks, at=150).mean
    stamps = {p: p.stat().st_mtime for p in (run / "last.pt", Path("work/bench/results/slstm.json"),
                                             Path("work/bench/results/cv.json"))}

    # the benchmark folder and its dataset move (the original is gone), and work goes on from elsewhere
    shutil.copytree(start / "work", elsewhere / "moved")
    shutil.rmtree(start / "work")
    (tmp_path / "other").mkdir()
    monkeypatch.chdir(tmp_path / "other")
    moved = elsewhere / "moved"
    assert _evaluate(moved / "bench" / "runs" / "slstm", moved / "ds", capsys) == before
    from trajpool.train.run import open_run

    assert open_run(moved / "bench" / "runs" / "slstm").data == moved / "ds"
    again = Predictor.from_checkpoint(moved / "bench" / "runs" / "slstm").predict(tracks, at=150).mean
    np.testing.assert_array_equal(again, predicted)
    assert cli_main(["report", str(moved / "bench"), "--out", str(tmp_path / "report"), "--scene-samples", "200"]) == 0
    html = (tmp_path / "report" / "report.html").read_text()
    assert "No scene pictures" not in html and "dataset was not found" not in html
    assert list((tmp_path / "report" / "figures").glob("scene_*.png"))
    # the same benchmark run again in its new place: nothing retrained, nothing evaluated again
    assert cli_main(["benchmark", "--data", str(moved / "ds"), "--out", str(moved / "bench"),
                     "--models", "slstm,cv", *TINY]) == 0
    for path, mtime in stamps.items():
        assert (moved / path.relative_to("work")).stat().st_mtime == mtime, path


def test_a_run_resumes_from_anywhere_and_one_moved_alone_finds_the_original_dataset(
        tmp_path: Path, monkeypatch, capsys) -> None:
    from trajpool.train.run import open_run

    monkeypatch.chdir(tmp_path)
    make_dataset(Path("ds"), per_lane=4, frames=200)
    args = ["train", "--data", "ds", "--out", "runs/a", "--model", "vlstm", "--max-steps", "2", "batch_size=32",
            "model_args.enc_dim=16", "model_args.dec_dim=16", "threads=1"]
    assert cli_main(args) == 0
    (tmp_path / "sub").mkdir()
    monkeypatch.chdir(tmp_path / "sub")  # the recorded ../../ds is relative to the run folder, not to here
    assert cli_main(["train", "--resume", str(tmp_path / "runs" / "a"), "--max-steps", "4"]) == 0
    assert json.loads((tmp_path / "runs" / "a" / "summary.json").read_text())["steps"] == 4
    shutil.move(tmp_path / "runs" / "a", tmp_path / "alone")  # without its dataset: the absolute path
    assert open_run(tmp_path / "alone").data == tmp_path / "ds"
