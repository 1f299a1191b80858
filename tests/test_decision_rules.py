"""scripts/decision_rules.py: which mode each point-prediction rule picks, and the RMSE it scores."""

import math

import numpy as np
import pytest


def _collected(plat: np.ndarray, cls: np.ndarray, prior=(0.9, 0.05, 0.05), keep_weight=1.0) -> dict:
    """n samples whose nine modes lie at x = lateral maneuver code (0 keep, 1 left, 2 right) + lon / 10,
    the same at 3 and 5 s; the truth at x = the class's lateral code, y = 0."""
    n = len(cls)
    modes = np.zeros((n, 9, 2, 2))
    for k in range(9):
        modes[:, k, :, 0] = k // 3 + (k % 3) / 10
    lon = np.array([0.6, 0.3, 0.1])
    logw = np.log(plat[:, :, None] * lon[None, None, :]).reshape(n, 9)
    lat = np.array([0, 1, 1, 2])[cls]  # class (keep, merge, left, right) → lateral label (a merge moves left)
    fut = np.zeros((n, 2, 2))
    fut[:, :, 0] = lat[:, None]
    return {"modes": modes, "mix": (np.exp(logw)[:, :, None, None] * modes).sum(1), "plat": plat, "logw": logw,
            "fut": fut, "cls": cls, "lat": lat, "keep_weight": np.array(keep_weight), "prior": np.array(prior)}


def test_each_rule_picks_its_mode(load_script):
    mod = load_script("decision_rules")
    keep = np.tile([0.9, 0.05, 0.05], (20, 1))
    keep[0] = [0.8, 0.15, 0.05]  # the keep sample with the highest p(left): the 95 % quantile lies below it
    plat = np.vstack([keep, [[0.7, 0.2, 0.1]], [[0.95, 0.03, 0.02]]])
    cls = np.array([0] * 20 + [2, 2])  # two left changes
    p = mod.points(_collected(plat, cls))
    x5 = {rule: pt[:, 1, 0] for rule, pt in p.items()}
    assert x5["deo"][-2:] == pytest.approx([0.0, 0.0])  # keep is most probable for both: lon 0 → x = 0
    assert x5["true_lateral_mode"][-2:] == pytest.approx([1.0, 1.0])  # the left mode, its best lon
    # prior^1: log 0.2 − log 0.05 > log 0.7 − log 0.9 for the first change; 0.03 / 0.05 < 0.95 / 0.9 for the other
    assert x5["prior^1"][-2:] == pytest.approx([1.0, 0.0])
    # far5: p(left) = 0.2 exceeds the keep samples' 95 % quantile of p(left) (< 0.15), 0.03 does not
    assert np.quantile(plat[:20, 1], 0.95) < 0.2
    assert x5["far5"][-2:] == pytest.approx([1.0, 0.0])
    assert x5["far5"][0] == pytest.approx(1.0)  # the keep sample above the threshold: a false alarm
    assert (x5["far5"][1:20] == 0).all()


def test_score_is_the_weighted_rmse_per_class(load_script):
    mod = load_script("decision_rules")
    plat = np.tile([0.9, 0.05, 0.05], (3, 1))
    c = _collected(plat, np.array([0, 0, 2]), keep_weight=4.0)
    point = np.zeros((3, 2, 2))
    point[0, :, 0] = 1.0  # keep: 1 m off laterally
    point[1, :, 1] = 2.0  # keep: 2 m off along the road
    point[2, :, 0] = 1.0  # left: exact (truth x = 1)
    s = mod.score(point, c)
    assert s["keep"]["rmse"][1] == pytest.approx(math.sqrt((1 + 4) / 2))
    assert s["keep"]["rmse_lat"][1] == pytest.approx(math.sqrt(1 / 2))
    assert s["left"]["rmse"] == pytest.approx([0.0, 0.0])
    assert s["overall"]["rmse"][0] == pytest.approx(math.sqrt((4 * 1 + 4 * 4 + 0) / 9))  # keep reweighted ×4
    assert s["right"]["rmse"] == [None, None] and s["merge"]["rmse_lat"] == [None, None]
