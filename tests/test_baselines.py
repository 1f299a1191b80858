"""Constant-velocity baselines: a velocity filtered against position noise (``cv``) and the two-point
rule (``cv_raw``), checked on hand-computed histories and through the real pipeline on noisy tracks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from scenes import SceneBuilder, to_table
from trajpool.constants import FT
from trajpool.models import baselines as B
from trajpool.models import create_model

T = torch.arange(1, 26, dtype=torch.float32) * 0.2  # (25,) s, the future steps
TAU = (torch.arange(16, dtype=torch.float32) - 15) * 0.2  # (16,) s, the history, 0 at t
METHODS = ("kalman", "two_point")


def straight_histories(b: int = 7, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(B, 16, 2) noise-free constant-velocity histories in every direction, their position at t and velocity."""
    g = torch.Generator().manual_seed(seed)
    angle = torch.rand(b, generator=g) * 2 * torch.pi
    speed = torch.rand(b, generator=g) * 35.0
    vel = torch.stack((speed * torch.cos(angle), speed * torch.sin(angle)), -1)  # (B, 2) m/s
    pos = torch.randn(b, 2, generator=g) * 3.0
    return pos[:, None] + vel[:, None] * TAU[None, :, None], pos, vel


@pytest.mark.parametrize("method", METHODS)
def test_noise_free_constant_velocity_is_extrapolated_exactly(method):
    hist, pos, vel = straight_histories()
    got = B.constant_velocity_xy(hist, T, B.cv_weights(method))
    torch.testing.assert_close(got, pos[:, None] + vel[:, None] * T[None, :, None], atol=2e-4, rtol=1e-5)


@pytest.mark.parametrize("method", METHODS)
def test_translating_the_history_translates_the_prediction(method):
    hist, _, _ = straight_histories(seed=1)
    hist = hist + torch.randn(hist.shape, generator=torch.Generator().manual_seed(2)) * 0.3  # any history
    shift = torch.tensor([4.0, -60.0])
    w = B.cv_weights(method)
    pos, vel = B.constant_velocity_state(hist, w)
    pos2, vel2 = B.constant_velocity_state(hist + shift, w)
    torch.testing.assert_close(vel2, vel, atol=1e-4, rtol=0)  # the velocity does not see the origin
    torch.testing.assert_close(pos2, pos + shift, atol=1e-4, rtol=0)


def test_two_point_rule_by_hand():
    """y at τ = −1.0 … 0 s: 0 2 2 6 6 7 m: the last point plus (7 − 6) m / 0.2 s, so 12 m at 1 s."""
    hist = torch.zeros(1, 16, 2)
    hist[0, :10, 1] = 100.0
    hist[0, 10:, 1] = torch.tensor([0.0, 2.0, 2.0, 6.0, 6.0, 7.0])
    assert create_model("cv_raw")(_batch(hist)).mean[0, 0, 4, 1].item() == pytest.approx(12.0, abs=1e-5)


def test_kalman_filter_limits():
    """No process noise → the least-squares line through all 16 points (a filter started from two
    points is the recursive least-squares fit); huge process noise (measurements trusted completely)
    → the position at t is the last point."""
    tau = np.arange(-15, 1) * 0.2  # s, 0 at t
    design = np.stack((np.ones(16), tau), axis=1)
    line = np.linalg.pinv(design)  # (2, 16): least-squares intercept at t and slope, by numpy
    np.testing.assert_allclose(B.kalman_weights(accel_psd=0.0), line, atol=1e-9)
    np.testing.assert_allclose(B.kalman_weights(accel_psd=1e12)[0], np.eye(16)[15], atol=1e-6)
    w = B.kalman_weights()
    assert np.argmax(w[0]) == 15 and w[0, 15] < 1  # mostly, not only, the last point

    def var_5s(w):  # noise variance at 5 s, in σ²
        return float(((w[0] + 5.0 * w[1]) ** 2).sum())

    assert var_5s(B._weights("kalman")[..., 0]) < var_5s(B.two_point_weights()) / 5


def test_bf16_autocast_keeps_the_estimate_in_float32():
    hist, pos, vel = straight_histories(seed=3)
    hist = hist + torch.tensor([0.0, 80.0])  # positions of ~90 m: bf16 would lose ~0.3 m
    with torch.autocast("cpu", dtype=torch.bfloat16):
        got = B.constant_velocity_xy(hist, T, B.cv_weights())
    assert got.dtype == torch.float32
    torch.testing.assert_close(got, pos[:, None] + torch.tensor([0.0, 80.0]) + vel[:, None] * T[None, :, None],
                               atol=5e-4, rtol=1e-5)


def test_registry_methods_and_checkpoint_round_trip():
    from trajpool.models.checkpoint import model_from_state, model_state

    assert create_model("cv").method == B.DEFAULT_METHOD == "kalman"
    assert create_model("cv_raw").method == "two_point" and not create_model("cv_raw").trainable
    assert model_from_state(model_state(create_model("cv"))).method == "kalman"
    assert "cv_weights" not in create_model("cv").state_dict()  # derived from the config, not stored
    with pytest.raises(ValueError, match=r"model_args.method='lsq'.*removed"):
        create_model("cv", method="lsq")


# --- through the pipeline: NGSIM columns → clean → Dataset → evaluate_model ------------------------------

def noisy_straight_dataset(sigma: float = 0.05, vehicles: int = 20, seed: int = 0):
    """Straight constant-speed tracks (30–90 ft/s, slight lateral drift) with ``sigma`` m of Gaussian
    position noise per axis, made as the readers' columns are and prepared as ``prepare`` does."""
    from trajpool.data.cleaning import clean
    from trajpool.data.dataset import Dataset

    rng = np.random.default_rng(seed)
    s = SceneBuilder()
    for i in range(vehicles):
        s.straight(i + 1, 1 + i % 5, y_at=300.0 * i, speed=float(rng.uniform(30, 90)), f0=1, f1=200,
                   vx=float(rng.uniform(-0.5, 0.5)))
    cols = s.columns()
    for c in ("Local_X", "Local_Y"):
        cols[c] = cols[c] + rng.normal(0.0, sigma / FT, len(cols[c]))
    table, _ = clean(to_table(cols))
    return Dataset.from_tracks(table)


@pytest.fixture(scope="module")
def noisy_dataset():
    return noisy_straight_dataset()


def test_filtered_velocity_meets_the_noisy_track_target(noisy_dataset):
    from trajpool.evaluate.evaluate import evaluate_model

    out = {}
    for label, name in (("kalman", "cv"), ("raw", "cv_raw")):
        res = evaluate_model(create_model(name), noisy_dataset, split="test")["subsets"]["overall"]
        assert res["n"] > 500
        out[label] = res["rmse"]
    assert out["kalman"][4] <= 0.6  # measured 0.46
    assert out["raw"][4] >= 2.0  # 5 cm of noise → ~0.35 m/s of velocity noise (measured 2.64)
    assert all(a < b for a, b in zip(out["kalman"], out["raw"]))


def test_noise_free_straight_tracks_give_zero_error_through_the_pipeline():
    from trajpool.evaluate.evaluate import evaluate_model

    ds = noisy_straight_dataset(sigma=0.0, vehicles=10)
    for name in ("cv", "cv_raw"):
        rmse = evaluate_model(create_model(name), ds, split="train")["subsets"]["overall"]["rmse"]
        assert max(rmse) < 2e-3, (name, rmse)  # float32 positions of a few hundred metres


def _batch(hist_xy: torch.Tensor):
    from dataclasses import replace

    from trajpool.data.synthetic import random_batch

    return replace(random_batch(len(hist_xy), "cartesian", seed=0), hist_xy=hist_xy)


# --- cv_speed and ca ----------------------------------------------------------------------------------------

def _parabola(p: float, v: float, a: float) -> np.ndarray:
    tau = np.arange(-15, 1) * 0.2
    return p + v * tau + 0.5 * a * tau ** 2


def test_ca_filter_is_exact_on_constant_acceleration_and_is_the_quadratic_fit_without_process_noise():
    w = B.kalman_ca_weights()
    for p, v, a in ((0.0, 20.0, -1.5), (3.0, 10.0, 2.0)):
        np.testing.assert_allclose(w @ _parabola(p, v, a), [p, v, a], atol=1e-9)
    tau = np.arange(-15, 1) * 0.2
    quad = np.linalg.pinv(np.stack((np.ones(16), tau, 0.5 * tau ** 2), axis=1))  # numpy's least squares
    np.testing.assert_allclose(B.kalman_ca_weights(jerk_psd=0.0), quad, atol=1e-9)
    np.testing.assert_allclose(B.kalman_ca_weights(jerk_psd=1e12)[0], np.eye(16)[15], atol=1e-6)


def test_ca_extrapolates_a_parabola_and_a_braking_vehicle_stops_instead_of_reversing():
    hist = torch.zeros(3, 16, 2)
    hist[0, :, 0] = torch.tensor(_parabola(0.0, 0.5, 0.2), dtype=torch.float32)  # drifting right, accelerating
    hist[0, :, 1] = torch.tensor(_parabola(0.0, 20.0, 1.0), dtype=torch.float32)
    hist[1, :, 1] = torch.tensor(_parabola(0.0, 5.0, -4.0), dtype=torch.float32)  # stops after 1.25 s
    hist[2, :, 1] = torch.tensor(_parabola(0.0, -1.0, 0.0), dtype=torch.float32)  # rolling back: standing
    pred = create_model("ca")(_batch(hist)).mean[:, 0]  # (3, 25, 2)
    for k, tau in ((4, 1.0), (24, 5.0)):
        assert pred[0, k].tolist() == pytest.approx([0.5 * tau + 0.1 * tau ** 2, 20 * tau + 0.5 * tau ** 2], abs=1e-3)
    assert pred[1, 4, 1].item() == pytest.approx(5 * 1.0 - 2 * 1.0, abs=1e-3)
    assert pred[1, 24, 1].item() == pytest.approx(5 * 1.25 - 2 * 1.25 ** 2, abs=1e-3)  # held where it stopped
    assert pred[2, :, 1].abs().max().item() < 1e-3


def test_cv_speed_is_the_speed_along_the_heading_and_the_speed_anchor_of_the_recipe():
    import math
    from dataclasses import replace

    hist = torch.zeros(2, 16, 2)
    batch = replace(_batch(hist), ego_speed=torch.tensor([10.0, 25.0]),
                    ego_heading=torch.tensor([math.pi / 2, math.pi / 2 + 0.1]))
    got = create_model("cv_speed")(batch).mean[:, 0]
    tau = torch.arange(1, 26) * 0.2
    for b, (v, h) in enumerate(((10.0, math.pi / 2), (25.0, math.pi / 2 + 0.1))):
        torch.testing.assert_close(got[b], torch.stack((v * tau * math.cos(h), v * tau * math.sin(h)), -1),
                                   atol=1e-4, rtol=1e-5)
    model = create_model("csp", anchor="speed")
    torch.testing.assert_close(got, model.output_offset(batch))


def test_every_physics_baseline_is_registered_and_untrained():
    from trajpool.models.zoo import PHYSICS_BASELINES

    for name in PHYSICS_BASELINES:
        model = create_model(name)
        assert not model.trainable and model.name == name and model.representation == "cartesian"
