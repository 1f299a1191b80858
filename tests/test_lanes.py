"""The lane map and the lane context read from it (data/lanes.py) against hand-computed values; the map as
an artefact (support, disjoint rows, file, digest, datasets); its path through batch, model and config."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from trajpool.data.batch import BatchAssembler, FeatureConfig
from trajpool.data.lanes import BIN_M, COLUMNS, CONTEXT_DIM, MAX_LANES, MIN_ROWS, MIN_VEHICLES, LaneMap, lane_centres
from trajpool.data.synthetic import random_batch
from trajpool.errors import TrajpoolError
from trajpool.export import example_inputs, export_model, input_names
from trajpool.features import feature_config_for
from trajpool.models import create_model
from trajpool.models.checkpoint import model_from_state, model_state
from trajpool.train.config import TrainConfig

W = 3.66  # lane width, m


def road(lanes: int = 3, per_lane: int = 30, bins: int = 2, rec: int = 0, seed: int = 0):
    """Rows on ``lanes`` straight lanes (centres (l − ½)·W), spread over ``bins`` longitudinal bins,
    lateral positions centre ± up to 0.3 m placed symmetrically (so each median is the centre)."""
    rng = np.random.default_rng(seed)
    cols = {k: [] for k in ("rec", "lane", "x", "y")}
    for b in range(bins):
        for lane in range(1, lanes + 1):
            d = rng.uniform(0.0, 0.3, per_lane // 2)
            x = (lane - 0.5) * W + np.r_[d, -d, 0.0]
            cols["x"].append(x)
            cols["y"].append(b * BIN_M + rng.uniform(1.0, BIN_M - 1.0, len(x)))
            cols["lane"].append(np.full(len(x), lane))
            cols["rec"].append(np.full(len(x), rec))
    return {k: np.concatenate(v) for k, v in cols.items()}


def lane_map(r, vehicles=None) -> LaneMap:
    """The map of rows ``r`` (``rec`` is the road code), each row its own vehicle unless given."""
    vehicles = np.arange(len(r["x"])) if vehicles is None else vehicles
    roads = [f"road{i}" for i in range(int(r["rec"].max()) + 1)] if len(r["rec"]) else ["road0"]
    return LaneMap.from_rows(roads, r["rec"], r["lane"], r["x"], r["y"], vehicles, "test rows")


def context_of(r, vehicles=None):
    """The context of rows ``r`` from the map of the same rows."""
    return lane_map(r, vehicles).context(r["rec"], r["lane"], r["x"], r["y"])


def col(ctx, name):
    return ctx[:, COLUMNS.index(name)]


def test_offsets_and_lanes_to_each_side_by_hand():
    r = road(lanes=5)
    ctx = context_of(r)
    np.testing.assert_allclose(ctx[:, 0], r["x"] - (r["lane"] - 0.5) * W, atol=1e-5)
    np.testing.assert_array_equal(ctx[:, 1], np.minimum(r["lane"] - 1, MAX_LANES))  # lane 1 is the leftmost
    np.testing.assert_array_equal(ctx[:, 2], np.minimum(5 - r["lane"], MAX_LANES))
    assert ctx.dtype == np.float32 and ctx.shape == (len(r["x"]), CONTEXT_DIM)
    for k in (1, 2):  # a straight road: ahead as here, past the section's end too
        np.testing.assert_array_equal(col(ctx, f"own_ahead{k}"), 1)
        np.testing.assert_array_equal(col(ctx, f"left_ahead{k}"), ctx[:, 1])
        np.testing.assert_array_equal(col(ctx, f"right_ahead{k}"), ctx[:, 2])


def test_a_lane_that_ends_or_begins_ahead():
    """Bins 0–3 along the road: lane 3 (the rightmost) ends after bin 1; a lane 4 begins in bin 2."""
    r = road(lanes=3, bins=4)
    keep = ~((r["lane"] == 3) & (r["y"] >= 2 * BIN_M))
    r = {k: v[keep] for k, v in r.items()}
    exit_lane = road(lanes=4, bins=4, seed=3)
    add = (exit_lane["lane"] == 4) & (exit_lane["y"] >= 2 * BIN_M)
    r = {k: np.r_[r[k], exit_lane[k][add]] for k in r}
    ctx = context_of(r)
    b = np.floor(r["y"] / BIN_M).astype(int)
    lane3 = r["lane"] == 3
    np.testing.assert_array_equal(col(ctx, "own_ahead1")[lane3 & (b == 0)], 1)
    np.testing.assert_array_equal(col(ctx, "own_ahead1")[lane3 & (b == 1)], 0)  # ends in the next bin
    np.testing.assert_array_equal(col(ctx, "own_ahead2")[lane3 & (b == 0)], 0)  # ends two bins on
    lane2 = r["lane"] == 2
    np.testing.assert_array_equal(col(ctx, "right")[lane2 & (b == 1)], 1)
    np.testing.assert_array_equal(col(ctx, "right_ahead1")[lane2 & (b == 1)], 1)  # lane 4 is there instead
    lane4 = r["lane"] == 4
    np.testing.assert_array_equal(col(ctx, "left")[lane4 & (b == 2)], 2)
    np.testing.assert_array_equal(col(ctx, "right")[lane4 & (b == 2)], 0)


def test_the_centre_is_the_median_of_each_lane_and_bin_with_its_rows_and_vehicles():
    m = LaneMap.from_rows(["r"], np.zeros(4, int), np.array([2, 2, 2, 2]), np.array([1.0, 2.0, 10.0, 7.0]),
                          np.array([1.0, 2.0, 3.0, BIN_M + 1.0]), np.array([5, 5, 6, 7]), "hand")
    assert len(m.keys) == 2 and m.rows.tolist() == [3, 1] and m.vehicles.tolist() == [2, 1]
    assert m.centre.tolist() == [2.0, 7.0]  # median of 1, 2, 10 (not the mean, 4.33); the next bin apart
    assert (m.ybin.tolist(), m.lane.tolist()) == ([0, 1], [2, 2])
    _, even, _, _ = lane_centres(np.ones(4, np.int64), np.array([1.0, 2.0, 4.0, 9.0]))
    assert even.tolist() == [3.0]


def test_lanes_and_bins_of_other_recordings_do_not_mix():
    a, b = road(lanes=3, rec=0), road(lanes=5, rec=1, seed=1)
    b["x"] = b["x"] + 40.0  # another road, elsewhere
    both = {k: np.r_[a[k], b[k]] for k in a}
    ctx = context_of(both)
    n = len(a["x"])
    np.testing.assert_array_equal(ctx[:n], context_of(a))
    np.testing.assert_array_equal(ctx[n:], context_of(b))


def test_a_lane_seen_in_few_rows_or_by_one_vehicle_is_not_counted_but_its_rows_get_an_offset():
    r = road(lanes=3, bins=1)
    sparse = {"rec": np.zeros(3, int), "lane": np.full(3, 4), "x": np.array([12.5, 12.8, 13.1]),
              "y": np.array([5.0, 6.0, 7.0])}  # three rows in a fourth lane: below MIN_ROWS
    both = {k: np.r_[r[k], sparse[k]] for k in r}
    ctx = context_of(both)
    lane3 = both["lane"] == 3
    assert np.all(ctx[lane3, 2] == 0)  # lane 4 does not count as present
    np.testing.assert_allclose(ctx[-3:, 0], [-0.3, 0.0, 0.3], atol=1e-5)
    assert np.all(ctx[-3:, 1] == 2) and np.all(ctx[-3:, 2] == 0)  # three lanes present to its left, capped
    # 2 s (20 rows) of ONE vehicle in a fourth lane: rows enough, but no single vehicle makes a lane
    lone = {"rec": np.zeros(MIN_ROWS * 2, int), "lane": np.full(MIN_ROWS * 2, 4), "y": np.linspace(2, 40, MIN_ROWS * 2),
            "x": np.full(MIN_ROWS * 2, 12.8)}
    both = {k: np.r_[r[k], lone[k]] for k in r}
    vehicles = np.r_[np.arange(len(r["x"])), np.full(len(lone["x"]), 10_000)]
    m = lane_map(both, vehicles)
    assert not m.present[m.lane == 4].any() and m.vehicles[m.lane == 4].tolist() == [1]
    assert np.all(m.context(both["rec"], both["lane"], both["x"], both["y"])[both["lane"] == 3, 2] == 0)
    few = np.r_[np.arange(len(r["x"])), 10_000 + np.arange(len(lone["x"])) % (MIN_VEHICLES - 1)]
    assert not lane_map(both, few).present[lane_map(both, few).lane == 4].any()
    enough = np.r_[np.arange(len(r["x"])), 10_000 + np.arange(len(lone["x"])) % MIN_VEHICLES]
    assert lane_map(both, enough).present[lane_map(both, enough).lane == 4].all()


def test_translation_invariance_and_empty_input():
    r = road(lanes=4)
    base = context_of(r)
    moved = dict(r, x=r["x"] + 123.4, y=r["y"] + 7 * BIN_M)  # whole bins along the road
    np.testing.assert_allclose(context_of(moved), base, atol=1e-4)
    assert lane_map(r).context(np.zeros(0, int), np.zeros(0, int), np.zeros(0), np.zeros(0)).shape == (0, CONTEXT_DIM)


def test_rows_outside_the_map_read_it_and_nothing_else():
    """The map of one set of rows read by others (a test vehicle, rows after t): their context is a
    function of the row and the map; a lane or bin the map lacks gives offset 0 and no lane there."""
    r = road(lanes=3, bins=2)
    m = lane_map(r)
    probe = {"rec": np.zeros(3, int), "lane": np.array([2, 2, 3]), "x": np.array([W * 1.5 + 0.4, W * 1.5, 9.0]),
             "y": np.array([10.0, 3 * BIN_M + 5, 60.0])}
    ctx = m.context(probe["rec"], probe["lane"], probe["x"], probe["y"])
    assert ctx[0, 0] == pytest.approx(0.4, abs=1e-5) and ctx[0, 1:3].tolist() == [1, 1]
    assert ctx[1, 0] == 0.0 and ctx[1, 1:3].tolist() == [0, 0]  # bin 3: beyond the mapped road
    assert ctx[2, 0] == pytest.approx(9.0 - 2.5 * W, abs=1e-5)
    for i in range(3):  # one row at a time: the same
        np.testing.assert_array_equal(m.context(probe["rec"][i:i + 1], probe["lane"][i:i + 1], probe["x"][i:i + 1],
                                                probe["y"][i:i + 1]), ctx[i:i + 1])
    with pytest.raises(ValueError, match="road the map does not know"):
        m.context(np.array([-1]), np.array([1]), np.array([0.0]), np.array([0.0]))


def test_the_map_file_round_trip_digest_merge_and_refusals(tmp_path):
    a, b = lane_map(road(lanes=3)), lane_map(dict(road(lanes=4, seed=2), rec=np.zeros(4 * 31 * 2, int)))
    back = LaneMap.load(a.save(tmp_path / "a.npz"))
    assert back.digest == a.digest and back.roads == a.roads and back.source == "test rows"
    np.testing.assert_array_equal(back.centre, a.centre)
    assert a.digest != b.digest  # another road
    b2 = LaneMap.from_rows(["other"], np.zeros(len(b.road), int), b.lane, b.centre, b.ybin * BIN_M + 1,
                           np.arange(len(b.road)), "x")
    merged = a.merged(b2)
    assert merged.roads == ("road0", "other") and len(merged.road) == len(a.road) + len(b2.road)
    assert a.merged(a).digest == a.digest  # a road both have keeps this map's entries
    (tmp_path / "junk.npz").write_bytes(b"no")
    from trajpool.errors import InputError

    with pytest.raises(InputError, match="junk.npz.*not a trajpool lane map"):
        LaneMap.load(tmp_path / "junk.npz")
    s = a.summary()
    assert s["digest"] == a.digest and s["roads"]["road0"]["lanes"].keys() == {1, 2, 3}


def test_batch_carries_the_context_of_the_ego_at_t(ds):
    idx = np.arange(0, ds.num_samples, 3)
    off = BatchAssembler(ds, FeatureConfig(representation="polar_vr", neighbourhood="distance"))(idx)
    assert off.ego_context is None
    asm = BatchAssembler(ds, FeatureConfig(representation="polar_vr", neighbourhood="distance", lane_context=True))
    on = asm(idx)
    tr = ds.tracks
    rows = np.asarray(ds.samples["row"])[idx]
    want = ds.lane_map.context(ds.row_roads(ds.lane_map)[rows], np.asarray(tr["lane"])[rows],
                               np.asarray(tr["x"])[rows], np.asarray(tr["y"])[rows])
    assert on.ego_context is not None and on.ego_context.dtype == torch.float32
    np.testing.assert_array_equal(on.ego_context.numpy(), want)
    assert torch.equal(on.hist, off.hist) and torch.equal(on.nbr_hist, off.nbr_hist)  # nothing else changes
    assert (COLUMNS.index("left"), COLUMNS.index("right_ahead2")) == (1, 8)


def with_context(batch, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    ctx = torch.randint(0, 3, (len(batch), CONTEXT_DIM), generator=g).float()
    ctx[:, 0] = torch.randn(len(batch), generator=g)
    return replace(batch, ego_context=ctx)


@pytest.mark.parametrize("name", ["csp", "polar_vr"])
def test_model_uses_the_context_and_refuses_a_batch_without_it(name):
    torch.manual_seed(0)
    model = create_model(name, lane_context=True, maneuvers=True)
    assert feature_config_for(model).lane_context is True
    plain = random_batch(6, model.representation, model.neighbourhood, seed=1)
    with pytest.raises(ValueError, match="lane context"):
        model(plain)
    a, b = with_context(plain, 0), with_context(plain, 1)
    pa, pb = model(a, modes="all"), model(b, modes="all")
    assert not torch.allclose(pa.mean, pb.mean)  # the context changes the prediction
    assert not torch.allclose(pa.lat_logits, pb.lat_logits)
    pa.mean.sum().backward()
    assert model.context.weight.grad is not None and model.context.weight.grad.abs().sum() > 0
    without = create_model(name, maneuvers=True)
    assert not hasattr(without, "context") and feature_config_for(without).lane_context is False
    without(plain)  # a model without lane context ignores a batch's context or its absence


def test_lane_context_survives_a_checkpoint_and_is_decided_by_the_model():
    model = create_model("polar_vr", lane_context=True)
    again = model_from_state(model_state(model))
    assert again.lane_context is True and again.config.lane_context is True
    b = with_context(random_batch(4, "polar_vr", "distance", seed=2))
    model.eval(), again.eval()
    with torch.no_grad():
        torch.testing.assert_close(model(b, modes="all").mean, again(b, modes="all").mean)
    cfg = TrainConfig()
    assert cfg.features_for(model).lane_context is True  # from the model, the run's default False notwithstanding
    asked = replace(cfg, features=replace(cfg.features, lane_context=True))
    with pytest.raises(TrajpoolError, match="lane_context"):
        asked.features_for(create_model("polar_vr"))  # asked for in features, but the model has no context layer


def test_export_takes_the_context_as_a_fifth_input(tmp_path):
    torch.manual_seed(0)
    model = create_model("csp", lane_context=True, maneuvers=True).eval()
    assert input_names(model) == ("hist", "nbr_hist", "nbr_mask", "nbr_cell", "ego_context")
    assert input_names(create_model("csp")) == ("hist", "nbr_hist", "nbr_mask", "nbr_cell")
    loaded = torch.jit.load(str(export_model(model, "torchscript", tmp_path / "m.pt")))
    for seed in (1, 2):
        batch = with_context(random_batch(3, "cartesian", "grid", seed=seed), seed)
        inputs = (batch.hist, batch.nbr_hist, batch.nbr_mask, batch.nbr_cell, batch.ego_context)
        with torch.no_grad():
            want = model(batch, modes="all")
            got = loaded(*inputs)
            torch.testing.assert_close(got[0], want.mean, atol=1e-4, rtol=1e-4)
            torch.testing.assert_close(got[2], want.log_weights, atol=1e-4, rtol=1e-4)
            with pytest.raises(RuntimeError):
                loaded(*inputs[:4])  # the context is not optional in the graph
    assert len(example_inputs(model)) == 5 and example_inputs(model)[4].shape == (4, CONTEXT_DIM)


def test_onnx_export_of_a_lane_context_model(tmp_path):
    ort = pytest.importorskip("onnxruntime")
    torch.manual_seed(0)
    model = create_model("polar_vr", lane_context=True, maneuvers=True).eval()
    session = ort.InferenceSession(str(export_model(model, "onnx", tmp_path / "m.onnx")),
                                   providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == list(input_names(model))
    batch = with_context(random_batch(5, "polar_vr", "distance", seed=4), 4)
    inputs = (batch.hist, batch.nbr_hist, batch.nbr_mask, batch.nbr_cell, batch.ego_context)
    got = session.run(None, {n: t.numpy() for n, t in zip(input_names(model), inputs)})
    with torch.no_grad():
        want = model(batch, modes="all")
    np.testing.assert_allclose(got[0], want.mean.numpy(), atol=1e-3, rtol=1e-4)


# --- the map of a prepared dataset --------------------------------------------------------------------------

def test_a_prepared_dataset_maps_its_training_vehicles_only(tmp_path):
    """The map is made from the vehicles with training samples and no evaluated sample: moving every
    test vehicle's rows changes neither the map nor any training vehicle's context."""
    from train_data import make_tracks
    from trajpool.data.dataset import LANE_MAP_FILE, open_dataset
    from trajpool.data.prepare import write_dataset

    table = make_tracks(per_lane=12, frames=260)
    ds = open_dataset(write_dataset(table, tmp_path / "a"))
    assert (tmp_path / "a" / LANE_MAP_FILE).exists() and ds.meta["lane_map"]["digest"] == ds.lane_map.digest
    assert ds.lane_map.roads == ("us101",) and ds.lane_map.present.any()
    split = np.asarray(ds.samples["split"])
    rows = np.asarray(ds.samples["row"])
    evaluated = np.unique(np.asarray(ds.tracks["vehicle"])[rows[split != 0]])
    moved = table
    moved.x = np.where(np.isin(moved.vehicle, evaluated), moved.x + 0.7, moved.x)  # evaluated vehicles: 0.7 m right
    again = open_dataset(write_dataset(moved, tmp_path / "b"))
    assert again.lane_map.digest == ds.lane_map.digest
    train_rows = rows[split == 0]
    np.testing.assert_array_equal(again.lane_context[train_rows], ds.lane_context[train_rows])
    test_rows = rows[split == 2]
    mapped = ds.lane_context[test_rows, 0] != 0  # rows in a lane and bin the map has (the rest read offset 0)
    assert mapped.mean() > 0.5
    np.testing.assert_allclose(again.lane_context[test_rows[mapped], 0], ds.lane_context[test_rows[mapped], 0] + 0.7,
                               atol=1e-4)


def test_an_evaluation_only_set_keeps_a_disjoint_share_for_its_map_or_reads_a_given_one(tmp_path):
    from train_data import make_tracks
    from trajpool.data.build import PrepareConfig
    from trajpool.data.dataset import open_dataset
    from trajpool.data.prepare import write_dataset
    from trajpool.data.splits import TEST_MAP_SHARE

    table = make_tracks(per_lane=15, frames=220, seed=4)
    own = open_dataset(write_dataset(table, tmp_path / "own", PrepareConfig(split="test")))
    counts = own.summary()["samples"]
    assert counts["val"] == 0 and counts["train"] > 0 and counts["test"] > 0
    veh = np.asarray(own.tracks["vehicle"])[np.asarray(own.samples["row"])]
    map_vehicles = np.unique(veh[np.asarray(own.samples["split"]) == 0])
    assert len(map_vehicles) == round(TEST_MAP_SHARE * len(np.unique(veh)))
    assert not np.isin(veh[np.asarray(own.samples["split"]) == 2], map_vehicles).any()  # disjoint
    path = own.lane_map.save(tmp_path / "map.npz")
    given = open_dataset(write_dataset(table, tmp_path / "given", PrepareConfig(split="test", lane_map=str(path))))
    assert given.summary()["samples"]["train"] == 0 and given.lane_map.digest == own.lane_map.digest
    assert given.meta["lane_map"]["given"] == str(path.resolve())
