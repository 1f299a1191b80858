"""Causality of the whole input path (docs/reference.md §4, §10): every model input at t depends on
frames ≤ t and the lane map only.

Raw NGSIM columns → ``cleaning.clean`` → ``Dataset.from_tracks`` → ``BatchAssembler``: changing every
row after t (ego and neighbours alike: x, y, speed, accel, lane) leaves every input field of the
samples at t bitwise identical, for every registered model's feature settings and every feature
option. The old centred heading fails the same check (so the check can fail). Train/serve agree:
``predict`` on a track table cut at t gives the inputs of the prepared sample at t, and the CLI's
output at T does not depend on the rows after T.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
import torch

import scenes
from trajpool.data import build
from trajpool.data.batch import BatchAssembler, FeatureConfig
from trajpool.data.batch_types import Batch
from trajpool.data.cleaning import clean
from trajpool.data.dataset import Dataset, open_dataset
from trajpool.data.heading import centred_heading
from trajpool.data.lanes import LaneMap, map_from_tables
from trajpool.data.prepare import prepare
from trajpool.data.readers import read_tracks
from trajpool.data.writers import write_ngsim_text
from trajpool.evaluate.evaluate import feature_config_for
from trajpool.features import REPRESENTATIONS
from trajpool.models import MODELS, create_model

T = scenes.T_CAUSAL
NGSIM_NAME = "trajectories-0750am-0805am.txt"
# every field of Batch that a model sees as input (not the targets fut/fut_xy/fut_mask, the labels or index)
# ego_context: read from the lane map (data/lanes.py), an artefact made before the drive; the map is
# fixed here (one map for both tables), as it is in training, evaluation and predict
INPUT_FIELDS = ("hist", "nbr_hist", "nbr_mask", "nbr_cell", "hist_xy", "nbr_xy", "ego_speed", "ego_heading",
                "ego_context")
TARGET_FIELDS = ("fut", "fut_mask", "fut_xy", "lat", "lon", "cls", "index", "representation")


def test_input_fields_cover_the_batch():
    names = {f.name for f in Batch.__dataclass_fields__.values()}
    assert names == set(INPUT_FIELDS) | set(TARGET_FIELDS)


def model_feature_configs() -> dict[str, FeatureConfig]:
    """The FeatureConfig each registered model is evaluated with."""
    return {name: feature_config_for(create_model(name)) for name in MODELS.names()}


OPTION_CONFIGS = [FeatureConfig(rep, nbh) for rep, nbh in itertools.product(REPRESENTATIONS, ("grid", "distance"))]
OPTION_CONFIGS += [FeatureConfig("cartesian", nbh, frame="moving") for nbh in ("grid", "distance")]
OPTION_CONFIGS += [FeatureConfig(rep, "distance", lane_context=True) for rep in REPRESENTATIONS]
ALL_CONFIGS = {**{f"model-{k}": v for k, v in model_feature_configs().items()},
               **{f"{c.representation}-{c.neighbourhood}-{c.frame}-lanes{int(c.lane_context)}": c
                  for c in OPTION_CONFIGS}}


def scene_map(cols: dict[str, np.ndarray]) -> LaneMap:
    """One lane map of the scene (every row before the perturbation: any fixed map will do)."""
    table, _ = clean(scenes.to_table(cols))
    return map_from_tables(table, "the causality scene")


def dataset_of(cols: dict[str, np.ndarray], speed_source: str = "recorded", lane_map: LaneMap | None = None) -> Dataset:
    """The real path from raw columns: SI table, cleaning, samples/labels/neighbours/headings.

    The speed source is fixed: ``speed_source="auto"`` chooses it per recording from the jitter of all
    its rows (data/speeds.py), a choice about the recording's sensor made once at prepare time, like
    the lane map; the perturbed future rows here are noisy enough to flip it
    (``test_the_auto_speed_source_is_chosen_per_recording``)."""
    from trajpool.data.build import PrepareConfig

    table, _ = clean(scenes.to_table(cols))
    return Dataset.from_tracks(table, PrepareConfig(speed_source=speed_source),  # type: ignore[arg-type]
                               lane_map=lane_map)


def samples_at(ds: Dataset, t: int) -> tuple[np.ndarray, np.ndarray]:
    """(sample indices at frame t, their vehicles), by vehicle."""
    k = ds.sample_keys()
    idx = np.flatnonzero(k["frame"] == t)
    idx = idx[np.argsort(k["vehicle"][idx], kind="stable")]
    return idx, k["vehicle"][idx]


def assert_inputs_equal(a: Batch, b: Batch, what: str = "") -> None:
    for name in INPUT_FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:  # no lane context assembled
            assert x is None and y is None, f"{what}{name}: present in one batch only"
            continue
        assert x.dtype == y.dtype and x.shape == y.shape, \
            f"{what}{name}: {x.dtype}{tuple(x.shape)} vs {y.dtype}{tuple(y.shape)}"
        assert torch.equal(x, y), f"{what}{name} differs (max |Δ| {(x.double() - y.double()).abs().max().item():.3g})"


def differing_inputs(a: Batch, b: Batch) -> list[str]:
    return [n for n in INPUT_FIELDS if getattr(a, n) is not None and (getattr(a, n).shape != getattr(b, n).shape
            or not torch.equal(getattr(a, n), getattr(b, n)))]


@pytest.fixture(scope="module")
def scene_pair():
    cols = scenes.causality_scene().columns()
    return cols, scenes.perturb_after(cols, T)


@pytest.fixture(scope="module")
def datasets(scene_pair):
    fixed = scene_map(scene_pair[0])
    return dataset_of(scene_pair[0], lane_map=fixed), dataset_of(scene_pair[1], lane_map=fixed)


def test_the_scene_exercises_what_it_should(scene_pair, datasets):
    cols, other = scene_pair
    late = cols["Frame_ID"] > T
    for c in ("Local_X", "Local_Y", "v_Vel", "v_Acc", "Lane_ID"):  # every future row changed in each column
        assert np.mean(cols[c][late] != other[c][late]) > 0.8, c
    np.testing.assert_array_equal(cols["Local_X"][~late], other["Local_X"][~late])
    full, pert = datasets
    idx, veh = samples_at(full, T)
    assert veh.tolist() == [10, 11, 12, 13, 14, 15, 16, 18]  # 17 entered at 35: no 3 s of history
    np.testing.assert_array_equal(samples_at(pert, T)[1], veh)
    assert full.samples["lon"][idx].tolist() != pert.samples["lon"][idx].tolist() or \
        full.samples["lat"][idx].tolist() != pert.samples["lat"][idx].tolist()  # the targets do change
    # the ego at t has neighbours in both neighbourhoods, and its heading already turns left
    lo, hi = full.neighbour_range("grid")
    dlo, dhi = full.neighbour_range("distance")
    ego = idx[0]
    assert hi[ego] - lo[ego] >= 4 and dhi[ego] - dlo[ego] >= 4
    heading = np.asarray(full.tracks["heading"])[full.samples["row"][ego]]
    assert heading == pytest.approx(math.atan2(30.0, -0.6 * 8), abs=1e-5)  # frames 52…60 of the ramp in 50…60
    # vehicle 13 stands until frame 64: its heading at t is π/2, whatever it does afterwards
    assert np.asarray(full.tracks["heading"])[full.samples["row"][idx[3]]] == np.float32(math.pi / 2)
    # the per-recording minimum of y is set by a future row in the perturbed table (the old origin moved)
    assert np.min(other["Local_Y"][late]) < np.min(other["Local_Y"][~late])


@pytest.mark.parametrize("name", list(ALL_CONFIGS))
def test_rows_after_t_do_not_change_any_input_at_t(datasets, name):
    fc = ALL_CONFIGS[name]
    full, pert = datasets
    idx, _ = samples_at(full, T)
    pidx, _ = samples_at(pert, T)
    a, b = BatchAssembler(full, fc)(idx), BatchAssembler(pert, fc)(pidx)
    assert_inputs_equal(a, b, f"{name}: ")
    assert a.nbr_mask.any() and not torch.equal(a.fut_xy, b.fut_xy)  # real neighbours; the future did change
    for i in range(len(idx)):  # one at a time too (the padding K of a batch is not an input of a sample)
        assert_inputs_equal(BatchAssembler(full, fc)(idx[i:i + 1]), BatchAssembler(pert, fc)(pidx[i:i + 1]))


@pytest.mark.parametrize("rep", ["polar", "polar_vr"])
def test_the_old_centred_heading_fails_this_check(scene_pair, monkeypatch, rep):
    monkeypatch.setattr(build, "causal_heading", centred_heading)
    full, pert = dataset_of(scene_pair[0]), dataset_of(scene_pair[1])
    fc = FeatureConfig(rep, "distance")
    a, b = BatchAssembler(full, fc)(samples_at(full, T)[0]), BatchAssembler(pert, fc)(samples_at(pert, T)[0])
    # Polar: φ of the ego at r = 0 is its heading; Polar-Vr: every Vr, the neighbours' too
    want = {"hist", "ego_heading"} | ({"nbr_hist"} if rep == "polar_vr" else set())
    assert set(differing_inputs(a, b)) == want
    cart = FeatureConfig("cartesian", "distance")  # the Cartesian inputs never held the heading, only the
    a, b = BatchAssembler(full, cart)(samples_at(full, T)[0]), BatchAssembler(pert, cart)(samples_at(pert, T)[0])
    assert differing_inputs(a, b) == ["ego_heading"]  # ego_heading field (read by the speed anchor)


def test_an_origin_taken_over_all_rows_fails_this_check(scene_pair, monkeypatch):
    """The float32 packing origin used to be the min over the recording's rows, future ones included."""
    from trajpool.data import batch as batch_mod

    def min_origin(rec, frame, x, y, n_rec):
        x0, y0 = np.zeros(n_rec), np.zeros(n_rec)
        first = np.flatnonzero(np.r_[True, rec[1:] != rec[:-1]])
        x0[rec[first]] = np.minimum.reduceat(x, first)
        y0[rec[first]] = np.minimum.reduceat(y, first)
        return x0, y0

    monkeypatch.setattr(batch_mod, "recording_origins", min_origin)
    full, pert = dataset_of(scene_pair[0]), dataset_of(scene_pair[1])
    fc = FeatureConfig("cartesian", "grid")
    a, b = BatchAssembler(full, fc)(samples_at(full, T)[0]), BatchAssembler(pert, fc)(samples_at(pert, T)[0])
    assert "hist_xy" in differing_inputs(a, b)  # last-bit differences, but not bitwise identical


# ---- train / serve ----------------------------------------------------------------------------------

class Recorder(torch.nn.Module):
    """A model that remembers the batches it was given."""

    def __init__(self, inner: torch.nn.Module) -> None:
        super().__init__()
        self.inner = inner
        self.name = getattr(inner, "name", "model")
        self.batches: list[Batch] = []

    def forward(self, batch: Batch, modes: str = "all"):
        self.batches.append(batch)
        return self.inner(batch, modes=modes)


def write_ngsim(path, cols):
    path.parent.mkdir(parents=True, exist_ok=True)
    write_ngsim_text(path, cols)
    return path


@pytest.fixture(scope="module")
def prepared(tmp_path_factory, scene_pair):
    """The full scene as an NGSIM file prepared on disk, and the same file cut after frame T."""
    tmp = tmp_path_factory.mktemp("serve")
    cols = scene_pair[0]
    full = write_ngsim(tmp / "full" / NGSIM_NAME, cols)
    keep = cols["Frame_ID"] <= T
    cut = write_ngsim(tmp / "cut" / NGSIM_NAME, {c: v[keep] for c, v in cols.items()})
    return open_dataset(prepare([full], tmp / "ds")), cut


@pytest.mark.parametrize("name", [*MODELS.names(), "polar_vr+lanes", "csp+lanes"])
def test_predict_on_a_table_cut_at_t_sees_the_prepared_inputs(prepared, name):
    """``predict`` on the file cut at t, with the map the model was trained with (the dataset's), is fed
    exactly the evaluated inputs — the lane context included."""
    from trajpool.predict import Predictor

    ds, cut = prepared
    model = create_model(name.split("+")[0], lane_context=True) if "+" in name else create_model(name)
    fc = feature_config_for(model)
    features = {k: getattr(fc, k)
                for k in ("representation", "neighbourhood", "d_lat", "d_lon", "lane_context")}
    recorder = Recorder(model)
    pred = Predictor(recorder, features, lane_map=ds.lane_map).predict(read_tracks([cut]), at=T)
    assert pred.vehicle.tolist() == [10, 11, 12, 13, 14, 15, 16, 18] and len(recorder.batches) == 1
    served = recorder.batches[0]
    k = ds.sample_keys()
    order = [int(np.flatnonzero((k["vehicle"] == v) & (k["frame"] == T))[0]) for v in pred.vehicle]
    trained = BatchAssembler(ds, fc)(np.array(order))
    assert_inputs_equal(served, trained, f"{name}: ")
    assert (served.ego_context is not None) == fc.lane_context


def test_a_map_made_from_each_tables_own_rows_fails_this_check(scene_pair):
    """The lane context read from a map of every row of the table (the future's among them), as before
    the map was an artefact: rows after t then change the context at t."""
    own = [dataset_of(cols, lane_map=scene_map(cols)) for cols in scene_pair]
    fc = FeatureConfig("polar_vr", "distance", lane_context=True)
    a, b = (BatchAssembler(ds, fc)(samples_at(ds, T)[0]) for ds in own)
    assert differing_inputs(a, b) == ["ego_context"]


def test_predict_refuses_a_lane_context_model_without_a_map():
    from trajpool.errors import TrajpoolError
    from trajpool.predict import Predictor

    model = create_model("polar_vr", lane_context=True)
    with pytest.raises(TrajpoolError, match="reads the lane context, and no lane map was given.*trajpool map"):
        Predictor(model, {"representation": "polar_vr", "neighbourhood": "distance", "lane_context": True})


def test_cli_predict_output_ignores_rows_after_t(tmp_path, scene_pair):
    from test_predict import write_checkpoint
    from trajpool.cli import main

    cols, other = scene_pair
    drop = (other["Frame_ID"] > T + 20) & (other["Vehicle_ID"] == 15)  # and some later rows are missing
    other = {c: v[~drop] for c, v in other.items()}
    paths = []
    for i, c in enumerate((cols, other)):
        paths.append(write_ngsim(tmp_path / str(i) / NGSIM_NAME, c))
    assert paths[0].read_bytes() != paths[1].read_bytes()
    outputs = {}
    for name in ("polar_vr", "csp"):
        write_checkpoint(tmp_path / name / "best.pt", name)
        for i, path in enumerate(paths):
            out = tmp_path / f"{name}-{i}.json"
            argv = ["predict", str(tmp_path / name), "--tracks", str(path), "--at", str(T), "--out", str(out)]
            assert main(argv) == 0
            outputs[name, i] = out.read_bytes()
        assert outputs[name, 0] == outputs[name, 1], name
        assert len(json.loads(outputs[name, 0])["predictions"]) == 8


def test_gaps_filled_before_t_use_rows_up_to_t_only(scene_pair):
    """Cleaning interpolates short gaps; one that ends at or before t is filled from rows ≤ t."""
    cols, other = scene_pair
    gap = ((cols["Vehicle_ID"] == 10) & np.isin(cols["Frame_ID"], [56, 57, 58])) | \
          ((cols["Vehicle_ID"] == 12) & np.isin(cols["Frame_ID"], [T - 1]))  # the last frame before t
    full = dataset_of({c: v[~gap] for c, v in cols.items()})
    pert = dataset_of({c: v[~gap] for c, v in other.items()})
    assert len(full.tracks["frame"]) == len(cols["Frame_ID"])  # the 4 missing rows were interpolated back
    for fc in (FeatureConfig("polar_vr", "distance"), FeatureConfig("cartesian", "grid")):
        assert_inputs_equal(BatchAssembler(full, fc)(samples_at(full, T)[0]),
                            BatchAssembler(pert, fc)(samples_at(pert, T)[0]), f"{fc.representation}: ")


def test_the_auto_speed_source_is_chosen_per_recording(scene_pair):
    """"auto" keeps the recorded speeds of a smooth recording and replaces a jittery one's by the
    causal estimate from positions: a per-recording choice over all its rows (so the rows after t can
    flip it, as here, where they are noise), not a per-row input."""
    full, pert = (dataset_of(cols, speed_source="auto") for cols in scene_pair)
    assert full.speed_source()["used"] == "recorded" and pert.speed_source()["used"] == "positions"


def test_the_speed_from_positions_is_causal(scene_pair):
    """With the speed from positions (``causal_speed``), the ego's speed at t is unchanged by the rows
    after t (every input: the test above, for the recorded speed)."""
    full, pert = (dataset_of(cols, speed_source="positions") for cols in scene_pair)
    fc = feature_config_for(create_model("polar_vr"))
    a, b = BatchAssembler(full, fc)(samples_at(full, T)[0]), BatchAssembler(pert, fc)(samples_at(pert, T)[0])
    assert_inputs_equal(a, b)
