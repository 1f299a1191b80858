"""A dataset too small to train on is said when it is prepared and refused, naming why, when trained."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from train_data import make_tracks
from trajpool.cli import main as cli_main
from trajpool.data.build import PrepareConfig
from trajpool.data.prepare import DEFAULT_BATCH, split_warnings, write_dataset
from trajpool.data.tracks import TrackTable


def _late_vehicles(table: TrackTable, first_id: int = 1000) -> TrackTable:
    """The table with vehicle ids from ``first_id``: a short window of a long recording, where Deo's split by
    id (``split=vehicle``: ids up to 0.7 × the largest train) puts no vehicle in train."""
    cols = table.columns()
    cols["vehicle"] = cols["vehicle"] + first_id
    return TrackTable.from_columns(cols, table.recordings)


def test_the_default_batch_is_train_configs() -> None:
    from trajpool.train import TrainConfig

    assert DEFAULT_BATCH == TrainConfig().batch_size


def test_split_warnings_name_the_split_and_the_counts() -> None:
    lines = split_warnings({"train": 0, "val": 965, "test": 20611}, "vehicle")
    assert len(lines) == 1 and lines[0].startswith("the training split has 0 samples (train 0 / val 965 / test "
                                                   "20,611 samples), fewer than one batch of 128")
    assert "split=random_vehicle" in lines[0]
    assert len(split_warnings({"train": 127, "val": 0, "test": 5}, "vehicle")) == 2
    assert split_warnings({"train": 128, "val": 1, "test": 1}, "vehicle") == []
    assert split_warnings({"train": 30, "val": 0, "test": 900}, "test") == []  # evaluated only: train is the map's
    assert split_warnings({"train": 0, "val": 0, "test": 0}, "test")[0].startswith("the test split is empty")


def test_prepare_warns_and_train_refuses_a_dataset_too_small_to_train_on(tmp_path: Path, caplog, capsys) -> None:
    with caplog.at_level(logging.WARNING, logger="trajpool.data.prepare"):
        data = write_dataset(_late_vehicles(make_tracks(per_lane=4, frames=200)), tmp_path / "late")
    assert "the training split has 0 samples" in caplog.text
    args = ["train", "--data", str(data), "--out", str(tmp_path / "run"), "--model", "vlstm", "--stride", "3"]
    assert cli_main(args) == 2
    err = capsys.readouterr().err
    assert f"{data}: the training split has 0 samples (0 at stride 3), fewer than one batch of 128" in err
    assert "lower batch_size" not in err and not (tmp_path / "run").exists()
    assert cli_main(["benchmark", "--data", str(data), "--out", str(tmp_path / "bench"), "--models", "csp,cv"]) == 2
    assert "the training split has 0 samples" in capsys.readouterr().err and not (tmp_path / "bench").exists()
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="trajpool.data.prepare"):
        write_dataset(make_tracks(per_lane=4, frames=200), tmp_path / "fine", PrepareConfig(split="random_vehicle"))
    assert "training split" not in caplog.text


@pytest.mark.parametrize("stride", [1, 40])
def test_a_dataset_that_trains_at_stride_one_is_left_to_the_loop(tmp_path: Path, stride: int) -> None:
    from trajpool.data.dataset import open_dataset
    from trajpool.data.prepare import too_small_to_train

    ds = open_dataset(write_dataset(make_tracks(per_lane=4, frames=200), tmp_path / "ds",
                                    PrepareConfig(split="random_vehicle")))
    assert len(ds.split_indices("train")) >= 128
    assert too_small_to_train(ds, 128, stride) is None  # at stride 40 the loop's own message says: lower stride
    assert "fewer than one batch of 100000" in (too_small_to_train(ds, 100000, stride) or "")
