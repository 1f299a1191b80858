"""Lane-change phases and detection (evaluate/phases.py), on hand-built samples and events."""

import math

import numpy as np
import pytest

from trajpool.constants import CLASS_NAMES
from trajpool.data.tracks import RecordingInfo
from trajpool.evaluate.bootstrap import combine_seeds
from trajpool.evaluate.phases import detection, detection_intervals, lane_change_times, phase_table
from trajpool.evaluate.samples import SampleErrors

KEEP, MERGE, LEFT, RIGHT = (CLASS_NAMES.index(c) for c in ("keep", "merge", "left", "right"))


class _Stub:
    """What lane_change_times reads of a dataset: sample keys, lane-change events and recordings."""

    def __init__(self, keys, events, recordings):
        self.keys, self.lane_change_events, self.recordings = keys, events, recordings

    def sample_keys(self, indices):
        return {k: np.asarray(v)[indices] for k, v in self.keys.items()}


def _stub() -> _Stub:
    # vehicle 1 changes left at frame 100 (from lane 6, an on-ramp: a merge) and right at frame 300;
    # vehicle 2 changes right at frame 50; vehicle 3 never changes
    events = {"recording": np.array([0, 0, 0]), "vehicle": np.array([1, 2, 1]), "frame": np.array([300, 50, 100]),
              "direction": np.array([1, 1, -1], np.int8), "from_lane": np.array([2, 3, 6])}
    keys = {"recording": np.zeros(7, np.int64), "vehicle": np.array([1, 1, 1, 1, 2, 3, 1]),
            "frame": np.array([70, 100, 140, 210, 99, 100, 1000])}
    info = RecordingInfo("r", "r.csv", "us101", {1: "mainline", 2: "mainline", 3: "mainline", 6: "onramp"})
    return _Stub(keys, events, [info])


def test_lane_change_times_hand_computed():
    tau, cls, event = lane_change_times(_stub(), np.arange(7))
    # frame 70: merge 3.0 s ahead; 100: at the crossing; 140: 4 s after the merge; 210: 9 s from both
    # changes, nearest is the right one 9 s ahead -> none; vehicle 2 at 99: 4.9 s after its change;
    # vehicle 3 never changes; frame 1000 is 70 s after
    np.testing.assert_allclose(tau, [3.0, 0.0, -4.0, np.nan, -4.9, np.nan, np.nan], atol=1e-6)
    assert cls.tolist() == [MERGE, MERGE, MERGE, 0, RIGHT, 0, 0]
    assert event.tolist() == [2, 2, 2, -1, 1, -1, -1]  # ids index the dataset's event table


def test_lane_change_times_without_lane_roles_is_left_not_merge():
    stub = _stub()
    stub.recordings = [RecordingInfo("r", "r.csv")]
    _, cls, _ = lane_change_times(stub, np.arange(3))
    assert cls.tolist() == [LEFT, LEFT, LEFT]


def _errors(sq, sq_lat, tau, lc_cls, cls, group, event=None, lat_prob=None, keep_weight=1.0) -> SampleErrors:
    n = len(tau)
    extra = {}
    if lat_prob is not None:
        lat = np.zeros(n, np.int8)
        extra = {"lat": lat, "lon": lat, "lat_prob": lat_prob, "lon_prob": np.tile([1.0, 0, 0], (n, 1))}
    return SampleErrors(np.arange(n), cls, group, sq, keep_weight, np.bincount(cls, minlength=4), **extra,
                        sq_lat=sq_lat, lc_tau=tau, lc_cls=lc_cls,
                        lc_event=np.arange(n) if event is None else event)


def test_phase_table_splits_by_time_to_crossing():
    tau = np.array([3.0, 2.0, 0.5, 0.0, -2.0, -3.0, np.nan], np.float32)
    sq = np.tile(np.arange(1, 8, dtype=np.float32)[:, None], (1, 25))  # sample i has squared error i + 1
    sq_lat = sq / 4
    lc_cls = np.array([LEFT] * 6 + [0], np.int8)
    cls = np.array([LEFT, LEFT, LEFT, KEEP, KEEP, KEEP, KEEP], np.int8)
    table = phase_table(_errors(sq, sq_lat, tau, lc_cls, cls, np.array([0, 0, 1, 1, 2, 2, 3]), keep_weight=2.0))
    left = table["left"]
    assert left["before_2s"]["n"] == 1 and left["before_2s"]["rmse"][0] == pytest.approx(1.0)
    assert left["last_2s"]["n"] == 2 and left["last_2s"]["vehicles"] == 2  # τ = 2.0 and 0.5
    assert left["last_2s"]["rmse"][4] == pytest.approx(math.sqrt((2 + 3) / 2))
    # τ = 0 and −2 (keep samples, weight 2 each): the weight cancels between them
    assert left["first_2s_after"]["n"] == 2
    assert left["first_2s_after"]["rmse"][2] == pytest.approx(math.sqrt((4 + 5) / 2))
    assert left["first_2s_after"]["rmse_lat"][2] == pytest.approx(math.sqrt((4 + 5) / 8))
    assert left["first_2s_after"]["rmse_lon"][2] == pytest.approx(math.sqrt(3 * (4 + 5) / 8))
    assert left["after_2s"]["n"] == 1 and left["after_2s"]["rmse"][0] == pytest.approx(math.sqrt(6))
    assert table["right"]["last_2s"] == {"n": 0, "vehicles": 0, "rmse": [None] * 5, "rmse_lat": [None] * 5,
                                         "rmse_lon": [None] * 5}


def test_phase_table_ignores_masked_steps():
    sq = np.ones((2, 25), np.float32)
    sq[1, 10:] = np.nan  # the second sample's future ends after 2 s
    sq[0] *= 9
    tau = np.array([1.0, 1.0], np.float32)
    t = phase_table(_errors(sq, sq / 2, tau, np.array([RIGHT, RIGHT], np.int8), np.array([RIGHT, RIGHT], np.int8),
                            np.array([0, 1])))
    assert t["right"]["last_2s"]["rmse"][0] == pytest.approx(math.sqrt(5))
    assert t["right"]["last_2s"]["rmse"][4] == pytest.approx(3.0)


def test_phase_table_none_without_phase_fields():
    e = SampleErrors(np.arange(2), np.zeros(2, np.int8), np.arange(2), np.zeros((2, 25), np.float32), 1.0,
                     np.array([2, 0, 0, 0]))
    assert phase_table(e) is None and detection(e) is None


def test_phase_fields_come_together_and_round_trip(tmp_path):
    with pytest.raises(ValueError, match="come together; missing lc_cls, lc_event"):
        SampleErrors(np.arange(1), np.zeros(1, np.int8), np.arange(1), np.zeros((1, 25), np.float32), 1.0,
                     np.array([1, 0, 0, 0]), sq_lat=np.zeros((1, 25)), lc_tau=np.zeros(1))
    with pytest.raises(ValueError, match=r"lc_tau must be \(2,\)"):
        SampleErrors(np.arange(2), np.zeros(2, np.int8), np.arange(2), np.zeros((2, 25), np.float32), 1.0,
                     np.array([2, 0, 0, 0]), sq_lat=np.zeros((2, 25)), lc_tau=np.zeros(3), lc_cls=np.zeros(2),
                     lc_event=np.zeros(2))
    e = _errors(np.ones((2, 25)), np.ones((2, 25)) / 3, np.array([1.5, np.nan]), np.array([LEFT, 0]),
                np.array([LEFT, KEEP], np.int8), np.arange(2))
    back = SampleErrors.load(e.save(tmp_path / "e.npz"))
    for key in ("sq_lat", "lc_tau", "lc_cls", "lc_event"):
        np.testing.assert_array_equal(getattr(back, key), getattr(e, key))


def _detection_case():
    """20 keep samples with p(left) 0.00 … 0.95 (the 95 % quantile is 0.90 ⇒ 1 false alarm: 5 %); lane change A
    (vehicle 100) seen at τ = 4, 3, 1 s with p 0.5, 0.95, 0.99; lane change B (vehicle 101) at τ = 2, 1 with p
    0.1, 0.2 (never above); a sample 1 s after A with p 0.99 (after the crossing: not a recognition)."""
    p_keep = np.arange(20) * 0.05
    p_change = np.array([0.5, 0.95, 0.99, 0.1, 0.2, 0.99])
    p = np.concatenate((p_keep, p_change))
    lat_prob = np.stack((1 - p, p, np.zeros_like(p)), axis=1)
    tau = np.concatenate((np.full(20, np.nan), [4.0, 3.0, 1.0, 2.0, 1.0, -1.0]))
    lc_cls = np.array([0] * 20 + [LEFT] * 6, np.int8)
    cls = np.array([KEEP] * 20 + [LEFT] * 6, np.int8)  # (a keep sample after A would move the threshold)
    event = np.concatenate((np.full(20, -1), [7, 7, 7, 8, 8, 7]))
    group = np.concatenate((np.arange(20), [100, 100, 100, 101, 101, 100]))
    n = len(p)
    return _errors(np.ones((n, 25)), np.ones((n, 25)), tau, lc_cls, cls, group, event, lat_prob)


def test_detection_recall_and_lead_time():
    d = detection(_detection_case())
    assert d["threshold"]["left"] == pytest.approx(0.90)
    assert d["events"]["left"] == 2 and d["recall"]["left"] == pytest.approx(0.5)
    assert d["lead_time_s"]["left"] == pytest.approx(3.0)  # first exceeded 3 s before A's crossing
    assert d["events"]["right"] == 0 and d["recall"]["right"] is None and d["lead_time_s"]["right"] is None
    assert d["false_alarm_rate"] == 0.05


def test_detection_intervals_cover_and_seed_level():
    e = _detection_case()
    ci = detection_intervals([e], n_boot=400, seed=1)
    lo, hi = ci["recall_ci"]["left"]
    assert 0.0 <= lo <= 0.5 <= hi <= 1.0 and lo < hi  # two events: recall 0, 0.5 or 1 in a resample
    assert ci["lead_time_ci"]["left"] == pytest.approx([3.0, 3.0])  # only one event is ever recognised
    assert ci["recall_ci"]["right"] is None
    # a second seed whose heads never fire: the seed-mean recall's interval reaches lower
    quiet = _detection_case()
    quiet.lat_prob = quiet.lat_prob.copy()
    quiet.lat_prob[20:, 1] = 0.0
    two = detection_intervals([e, quiet], n_boot=400, seed=1)
    assert two["recall_ci"]["left"][0] <= lo


def test_combine_seeds_means_phases_and_detection():
    a, b = _detection_case(), _detection_case()
    b.sq_err = b.sq_err * 4
    results = []
    for e in (a, b):
        d = detection(e)
        results.append({"model": "m", "horizon": "deo", "split": "test", "stride": 1, "phases": phase_table(e),
                        "maneuver_metrics": {"lat": {"detection": d}, "lon": {}},
                        "subsets": {s: {"n": len(e), "rmse": [1.0] * 5} for s in ("overall",) + CLASS_NAMES}})
    out = combine_seeds(results, [a, b], [0, 1], n_boot=50)
    assert out["phases"]["left"]["last_2s"]["rmse"][0] == pytest.approx((1.0 + 2.0) / 2)
    det = out["maneuver_metrics"]["lat"]["detection"]
    assert det["recall"]["left"] == pytest.approx(0.5) and "recall_ci" in det


def test_lane_change_markdown_shows_the_phase_and_detection_figures():
    from trajpool.benchmark.render import axes_markdown, detection_markdown, phases_markdown

    e = _detection_case()
    d = {**detection(e), **detection_intervals([e], n_boot=100, seed=0)}
    entry = {"rmse": [1.0, 2.0, 3.0, 4.0, 5.0], "rmse_lat": [0.1, 0.2, 0.3, 0.4, 0.5],
             "rmse_lon": [0.9, 1.9, 2.9, 3.9, 4.9]}
    results = {"polar_vr": {"phases": phase_table(e), "maneuver_metrics": {"lat": {"detection": d}},
                            "subsets": {s: entry for s in ("overall",) + CLASS_NAMES}},
               "cv": {"subsets": {s: entry for s in ("overall",) + CLASS_NAMES}}}
    axes = axes_markdown(results, "T")
    assert "| cv | 3.00 (0.30, 2.90) / 5.00 (0.50, 4.90) |" in axes
    phases = phases_markdown(results, "T")
    assert "last 2 s before (n 3 / 2)" in phases and "| cv |" not in phases  # cv has no phases
    det = detection_markdown(results, "T")
    assert "| polar_vr (events 0 / 2 / 0) | — | — | 0.50 [" in det and "| 3.0 [3.0, 3.0] |" in det
    assert detection_markdown({"cv": results["cv"]}, "T") == "" == phases_markdown({"cv": results["cv"]}, "T")


def test_conventions_markdown_shows_the_three_points():
    from trajpool.benchmark.render import conventions_markdown

    entry = lambda r: {"rmse": [r] * 5, "rmse_lat": [r / 10] * 5, "rmse_lon": [r] * 5}  # noqa: E731
    subsets = ("overall",) + CLASS_NAMES
    results = {"csp": {"subsets": {s: entry(4.0) for s in subsets},
                       "point_conventions": {"mixture_mean": {s: entry(3.5) for s in subsets},
                                             "true_lateral_mode": {s: entry(2.0) for s in subsets}}},
               "cv": {"subsets": {s: entry(5.0) for s in subsets}, "point_conventions": None}}
    text = conventions_markdown(results, "T")
    assert "| csp | 4.00 (0.40) · 3.50 (0.35) · 2.00 (0.20) |" in text and "| cv |" not in text
