"""``trajpool plot``: one chosen scene drawn with the report's scene code, with or without a run's modes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from trajpool.cli import main as cli_main
from trajpool.data.dataset import open_dataset
from trajpool.models.config import ModelConfig
from trajpool.train import TrainConfig, train


def _lane_change(dataset: Path) -> tuple[int, int]:
    """(vehicle, frame) of a left-change test sample with neighbours."""
    ds = open_dataset(dataset)
    keys, cls = ds.sample_keys(), np.asarray(ds.labels["cls"])
    lo, hi = ds.neighbour_range("grid")
    i = int(np.flatnonzero((cls == 2) & (np.asarray(hi) - np.asarray(lo) > 1))[0])
    return int(keys["vehicle"][i]), int(keys["frame"][i])


def test_plot_draws_a_recorded_scene_and_a_runs_modes(dataset: Path, tmp_path: Path, capsys) -> None:
    vehicle, frame = _lane_change(dataset)
    out = tmp_path / "scene.png"
    assert cli_main(["plot", "--data", str(dataset), "--vehicle", str(vehicle), "--frame", str(frame),
                     "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    line = capsys.readouterr().out
    assert f"vehicle {vehicle} at frame {frame}" in line and "class left" in line and "recorded tracks only" in line
    cfg = TrainConfig(data=str(dataset), model="csp", out=str(tmp_path / "run"), batch_size=64, stride=5,
                      mse_epochs=0, nll_epochs=1, max_steps=3, norm_samples=256, threads=1,
                      model_args=ModelConfig(maneuvers=True, enc_dim=16, dec_dim=16))
    run = train(cfg)
    # the run's dataset when --data is not given
    assert cli_main(["plot", "--run", str(run), "--vehicle", str(vehicle), "--frame", str(frame), "--modes", "2",
                     "--out", str(tmp_path / "modes.png")]) == 0
    assert "csp (" in capsys.readouterr().out and (tmp_path / "modes.png").stat().st_size > 0


def test_plot_says_which_samples_exist(dataset: Path, tmp_path: Path, capsys) -> None:
    vehicle, _ = _lane_change(dataset)
    base = ["plot", "--data", str(dataset), "--out", str(tmp_path / "x.png")]
    assert cli_main([*base, "--vehicle", str(vehicle), "--frame", "1"]) == 2
    assert f"vehicle {vehicle} has no sample at frame 1; its samples lie at frames" in capsys.readouterr().err
    assert cli_main([*base, "--vehicle", "99999", "--frame", "1"]) == 2
    assert "no sample of vehicle 99999" in capsys.readouterr().err
    assert cli_main(["plot", "--vehicle", "1", "--frame", "1", "--out", str(tmp_path / "x.png")]) == 2
    assert "give the dataset: --data DATASET (or --run RUN_DIR" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_without_a_run_no_mode_is_drawn(dataset: Path) -> None:
    from matplotlib.patches import Ellipse

    from trajpool.commands.plot import _recorded_only
    from trajpool.report.figures import new_figure
    from trajpool.report.scene import SceneSample, draw_scene

    t = np.linspace(-3, 0, 16)
    s = SceneSample(hist_xy=np.stack((0 * t, 20 * t), 1), fut_xy=np.stack((0 * t[:1].repeat(25), np.arange(25.)), 1),
                    fut_mask=np.ones(25, bool), nbr_xy=np.zeros((0, 16, 2)), mean_xy=np.zeros((1, 25, 2)),
                    cov_xy=np.zeros((1, 25, 2, 2)), probs=np.ones(1))
    ax = new_figure(8, 3).subplots()
    draw_scene(ax, s)
    assert any(" p=" in str(line.get_label()) for line in ax.lines)  # the stand-in is drawn …
    _recorded_only(ax)
    assert not any(" p=" in str(line.get_label()) for line in ax.lines)  # … and taken off again
    assert not any(isinstance(p, Ellipse) for p in ax.patches)
    assert len(ax.lines) >= 2  # history and ground truth stay


def test_plot_chooses_between_recordings(tmp_path: Path, capsys) -> None:
    from dataclasses import replace

    from train_data import make_tracks
    from trajpool.data.prepare import write_units

    one, two = make_tracks(per_lane=3, frames=150, seed=1), make_tracks(per_lane=3, frames=150, seed=2)
    two = replace(two, recordings=[replace(two.recordings[0], name="second")])
    data = write_units([(one, None), (two, None)], tmp_path / "two")
    base = ["plot", "--data", str(data), "--vehicle", "2", "--frame", "100"]
    assert cli_main([*base, "--out", str(tmp_path / "a.png")]) == 2
    assert "is in recordings 0 (synthetic), 1 (second); choose one with --recording" in capsys.readouterr().err
    assert cli_main([*base, "--recording", "1", "--out", str(tmp_path / "a.png")]) == 0
    assert "(second, sample" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [["--vehicle", "x"], ["--recording", "-1"]])
def test_plot_numbers_are_checked(argv: list[str], dataset: Path, tmp_path: Path) -> None:
    with pytest.raises(SystemExit):
        cli_main(["plot", "--data", str(dataset), "--vehicle", "1", "--frame", "1", *argv,
                  "--out", str(tmp_path / "x.png")])
