"""Fixtures shared by several test modules (data builders themselves live in scenes.py / train_data.py).

- ``one_thread``: one intra-op torch thread for a module of tiny-tensor tests; a module opts in with
  ``pytestmark = pytest.mark.usefixtures("one_thread")``;
- ``table``: the hand-built maneuver scene (scenes.maneuver_scene) as a track table;
- ``ds``: the hand-built neighbour scene (scenes.neighbour_scene) as an in-memory dataset;
- ``dataset``: the synthetic training highway (train_data.make_dataset) prepared on disk;
- ``small_dataset``: a smaller one (2 vehicles a lane, 12 s), for tests that only need a valid dataset;
- ``load_script``: ``load_script("name")`` imports ``scripts/name.py`` (not a package) as a module.

All are module-scoped: built once for each module that uses them. The package is imported inside the
fixtures, so a module that uses none of them does not import it through this file.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from trajpool.data.dataset import Dataset
    from trajpool.data.tracks import TrackTable


@pytest.fixture(scope="module")
def one_thread():
    """Tiny tensors: one intra-op thread is faster and does not fight other processes for cores."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def load_script():
    """The measurement scripts live outside the package: import one by its file name."""
    import importlib.util

    def load(name: str):
        spec = importlib.util.spec_from_file_location(name, Path(__file__).parents[1] / "scripts" / f"{name}.py")
        module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
        spec.loader.exec_module(module)  # type: ignore[union-attr]
        return module

    return load


@pytest.fixture(scope="module")
def table() -> TrackTable:
    import scenes

    return scenes.to_table(scenes.maneuver_scene().columns())


@pytest.fixture(scope="module")
def ds() -> Dataset:
    import scenes
    from trajpool.data.dataset import Dataset

    return Dataset.from_tracks(scenes.to_table(scenes.neighbour_scene().columns()))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    from train_data import make_dataset

    return make_dataset(tmp_path_factory.mktemp("data") / "ds")


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory) -> Path:
    from train_data import make_dataset

    return make_dataset(tmp_path_factory.mktemp("small") / "ds", per_lane=2, frames=120)
