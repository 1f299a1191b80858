"""The physics baselines (kinematic, no learning): the floor every learned model must beat.

``cv`` (Kalman-filtered constant velocity), ``cv_raw`` (the two-point velocity), ``cv_speed`` (the
recorded speed at t along the heading at t: exactly the extrapolation that the ``anchor="speed"`` models
correct) and ``ca`` (constant acceleration from a Kalman filter, the speed along the road never below
0). Every table names the strongest of them on its set and horizon (docs/reference.md §7).

The velocity is estimated against position noise (docs/reference.md §5): a difference of the last two raw
positions, 0.2 s apart, turns 5 cm of noise into ~0.35 m/s of velocity noise and metres of error at
5 s. Every estimate here is a fixed linear filter of the 16 history points (the Kalman gains do not
depend on the data), so it is precomputed once as weights (2 [position at t, velocity], 16 points,
2 axes) and applied to a batch as one multiply-and-sum: batched, float32 even under autocast, and as
cheap as the two-point rule.

Velocity estimates (``cv`` is the Kalman filter, ``cv_raw`` the two-point rule):
- ``"kalman"``: a constant-velocity Kalman filter per axis over the whole 3 s history, started
  from the first two points; continuous white-noise acceleration of spectral density
  ``KALMAN_ACCEL_PSD`` (lateral, longitudinal) m²/s³ and measurement noise ``KALMAN_MEAS_STD`` m.
- ``"two_point"``: (p(t) − p(t − 0.2 s)) / 0.2 s, the model ``cv_raw``.

The filtered estimate is exact on noise-free constant velocity and invariant to translating the
history (position weights sum to 1, velocity weights to 0).

Measured (RMSE at 1 2 3 4 5 s, metres; the sample sets of ``evaluate_model``; a least-squares line
through the last second, measured beside them and removed, was worse than the Kalman filter on every
case: docs/ablations.md):

                                  kalman (cv)                two_point (cv_raw)
  straight, constant speed,       0.15 0.22 0.31 0.39 0.48   0.57 1.06 1.57 2.07 2.57
  5 cm noise (test fixture)
  simulated US-101, 15 min,       0.48 1.34 2.55 4.08 5.91   0.32 1.07 2.19 3.63 5.37
  noise-free (test split, /2)
    same + 5 cm noise             0.50 1.35 2.57 4.10 5.93   0.64 1.50 2.68 4.17 5.94
    same + 15 cm noise            0.64 1.49 2.70 4.24 6.07   1.70 3.33 5.13 7.13 9.33
    its 297 left changes, 5 cm    1.53 4.28 8.28 13.6 20.1   1.16 3.65 7.43 12.4 18.7
  tests/scenes.py maneuver scene  0.70 1.84 3.46 5.61 8.37   0.47 1.51 3.07 5.13 7.76
  (lane changes, braking), exact
    same + 5 cm noise             0.72 1.85 3.48 5.62 8.39   0.73 1.85 3.45 5.54 8.19

The Kalman filter weights the latest points most and still uses the whole history. Against the
two-point rule it ties at 5 cm of noise on the simulation (5.93 / 5.94 m at 5 s) and wins clearly at
15 cm (6.07 / 9.33 m); the price of any filtering is lag when the speed or the lane changes, so on
noise-free tracks (SUMO's simulation, the exact scene) the two-point rule is the strongest CV (5.37
against 5.91 m at 5 s) and ``cv_raw`` is the fairer floor there. The process noise trades the two
(only the ratio q / σ² shapes the weights): longitudinal 0.5, 1.0, 2.0 m²/s³ give 5.73, 5.62, 5.53 m
on the noise-free simulation but 0.61, 0.75, 0.92 m on the fixture.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch
from torch import nn

from trajpool.constants import FUT_LEN, HIST_LEN, MODEL_DT
from trajpool.data.batch_types import Batch
from trajpool.models.config import ModelConfig, Neighbourhood
from trajpool.models.normalization import check_stats
from trajpool.models.prediction import Prediction

CV_METHODS = ("kalman", "two_point")
DEFAULT_METHOD = "kalman"  # chosen by the measurements above
KALMAN_MEAS_STD = 0.1  # m, position noise per axis
KALMAN_ACCEL_PSD = (0.04, 0.2)  # m²/s³, (lateral x, longitudinal y)
# ``ca``: white-noise jerk of spectral density (lateral, longitudinal) m²/s⁵, chosen on the validation split
# of the built-in benchmark's data (RMSE at 3 / 5 s overall, m: q_lon 0.5 → 2.42 / 6.24, 2 → 2.32 / 6.08,
# 5 → 2.25 / 5.97, 10 → 2.21 / 5.91, 30 → 2.17 / 5.86; q_lat 0.005–0.1 within 0.05 m): the larger q, the
# more the filter trusts the latest points, which noise-free simulated tracks reward and recorded ones do
# not (an acceleration is a second difference of noisy positions), so it stops where the gain flattens
KALMAN_JERK_PSD = (0.02, 10.0)


def two_point_weights(n_hist: int = HIST_LEN, dt: float = MODEL_DT) -> np.ndarray:
    """(2, n_hist): the last point and the difference of the last two over ``dt``."""
    w = np.zeros((2, n_hist))
    w[0, -1] = 1.0
    w[1, -1], w[1, -2] = 1.0 / dt, -1.0 / dt
    return w


def kalman_weights(n_hist: int = HIST_LEN, dt: float = MODEL_DT, meas_std: float = KALMAN_MEAS_STD,
                   accel_psd: float = KALMAN_ACCEL_PSD[1]) -> np.ndarray:
    """(2, n_hist) weights of the filtered [position, velocity] at the last point of a constant-velocity
    Kalman filter (one axis) started from the first two points. The state estimate is a linear function
    of the measurements, x̂_k = A_k z, so the recursion is run on A (2, n) instead of on data."""
    f = np.array([[1.0, dt], [0.0, 1.0]])
    q = accel_psd * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
    r = meas_std ** 2
    a = np.zeros((2, n_hist))  # start: p = z1, v = (z1 − z0)/dt, with their covariance
    a[0, 1], a[1, 1], a[1, 0] = 1.0, 1.0 / dt, -1.0 / dt
    p = np.array([[r, r / dt], [r / dt, 2 * r / dt ** 2]])
    for k in range(2, n_hist):
        a, p = f @ a, f @ p @ f.T + q  # predict
        gain = p[:, 0] / (p[0, 0] + r)  # (2,) H = [1, 0]
        innovation = -a[0].copy()
        innovation[k] += 1.0  # z_k − H x̂
        a = a + np.outer(gain, innovation)
        p = p - np.outer(gain, p[0])
    return a


@lru_cache(maxsize=None)
def _weights(method: str) -> np.ndarray:
    if method == "kalman":
        per_axis = [kalman_weights(meas_std=KALMAN_MEAS_STD, accel_psd=q) for q in KALMAN_ACCEL_PSD]
    elif method == "two_point":
        per_axis = [two_point_weights()] * 2
    else:
        raise ValueError(f"unknown constant-velocity method {method!r}; valid: {', '.join(CV_METHODS)}")
    return np.stack(per_axis, axis=-1)  # (2, 16, 2)


def cv_weights(method: str = DEFAULT_METHOD) -> torch.Tensor:
    """(2 [position at t, velocity], 16 history points, 2 axes) float32 weights of ``method``."""
    return torch.from_numpy(_weights(method)).float()


def constant_velocity_state(hist_xy: torch.Tensor, weights: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, 16, 2) history (Cartesian m) → estimated position at t and velocity, (B, 2) m and m/s.
    Multiply-and-sum rather than a matmul so that autocast never runs it in bf16 (positions reach 90 m)."""
    est = (hist_xy.unsqueeze(1) * weights.to(hist_xy.dtype).unsqueeze(0)).sum(dim=2)  # (B, 2, 2)
    return est[:, 0], est[:, 1]


def constant_velocity_xy(hist_xy: torch.Tensor, t: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """(B, 16, 2) history (Cartesian m) → (B, T, 2) positions at times ``t`` (T,) s after the last
    point: estimated position + estimated velocity · t (``weights`` from ``cv_weights``, default method)."""
    pos, vel = constant_velocity_state(hist_xy, cv_weights() if weights is None else weights.to(hist_xy.device))
    return pos.unsqueeze(1) + vel.unsqueeze(1) * t.to(hist_xy.dtype).view(1, -1, 1)


def kalman_ca_weights(n_hist: int = HIST_LEN, dt: float = MODEL_DT, meas_std: float = KALMAN_MEAS_STD,
                      jerk_psd: float = KALMAN_JERK_PSD[1]) -> np.ndarray:
    """(3, n_hist) weights of the filtered [position, velocity, acceleration] at the last point of a
    constant-acceleration Kalman filter (one axis, white-noise jerk of spectral density ``jerk_psd``)
    started from the first three points; like ``kalman_weights`` run on the measurement weights."""
    f = np.array([[1.0, dt, dt ** 2 / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    q = jerk_psd * np.array([[dt ** 5 / 20, dt ** 4 / 8, dt ** 3 / 6], [dt ** 4 / 8, dt ** 3 / 3, dt ** 2 / 2],
                             [dt ** 3 / 6, dt ** 2 / 2, dt]])
    r = meas_std ** 2
    start = np.array([[0.0, 0.0, 1.0], [0.5 / dt, -2.0 / dt, 1.5 / dt],
                      [1.0 / dt ** 2, -2.0 / dt ** 2, 1.0 / dt ** 2]])  # (p, v, a) at z2 from (z0, z1, z2): exact
    # on a parabola
    a = np.zeros((3, n_hist))
    a[:, :3] = start
    p = r * start @ start.T  # its covariance under white measurement noise
    for k in range(3, n_hist):
        a, p = f @ a, f @ p @ f.T + q  # predict
        gain = p[:, 0] / (p[0, 0] + r)
        innovation = -a[0].copy()
        innovation[k] += 1.0
        a = a + np.outer(gain, innovation)
        p = p - np.outer(gain, p[0])
    return a


@lru_cache(maxsize=None)
def ca_weights() -> torch.Tensor:
    """(3 [position, velocity, acceleration at t], 16 history points, 2 axes) float32 weights of ``ca``."""
    per_axis = [kalman_ca_weights(jerk_psd=q) for q in KALMAN_JERK_PSD]
    return torch.from_numpy(np.stack(per_axis, axis=-1)).float()


def constant_acceleration_xy(hist_xy: torch.Tensor, t: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """(B, 16, 2) history → (B, T, 2) positions at ``t`` (T,) s: p + v τ + ½ a τ² laterally; along the
    road (+y) the speed v + a τ is held at 0 once it reaches it (a braking vehicle stops, never reverses;
    one already standing or rolling back is taken as standing)."""
    est = (hist_xy.unsqueeze(1) * weights.to(hist_xy.dtype).unsqueeze(0)).sum(dim=2)  # (B, 3, 2)
    pos, vel, acc = est[:, 0], est[:, 1], est[:, 2]
    tau = t.to(hist_xy.dtype).view(1, -1)  # (1, T)
    x = pos[:, :1] + vel[:, :1] * tau + 0.5 * acc[:, :1] * tau ** 2
    v_y, a_y = vel[:, 1:].clamp_min(0.0), acc[:, 1:]
    stop = torch.where(a_y < 0, v_y / (-a_y).clamp_min(1e-9), torch.full_like(v_y, float("inf")))
    tau_y = torch.minimum(tau, stop)  # time moving; after the stop the position holds
    y = pos[:, 1:] + v_y * tau_y + 0.5 * a_y * tau_y ** 2
    return torch.stack((x, y), dim=-1)


def speed_extrapolation_xy(speed: torch.Tensor, heading: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """(B,) speed (m/s) and heading (rad) at t → (B, T, 2) positions at ``t`` (T,) s about O: the
    recorded speed along the heading, exactly the ``anchor="speed"`` models' offset."""
    h = heading.view(-1, 1, 1)
    direction = torch.cat((torch.cos(h), torch.sin(h)), dim=2)  # (B, 1, 2)
    return speed.view(-1, 1, 1) * t.to(speed.dtype).view(1, -1, 1) * direction


MOTIONS = ("kalman", "two_point", "speed", "ca")  # the kinematic baselines' motion models


class Kinematic(nn.Module):
    """A physics baseline: ``motion`` "kalman" (``cv``), "two_point" (``cv_raw``), "speed" (``cv_speed``)
    or "ca" (``ca``) extrapolated over the 25 future steps. To make its NLL defined it outputs an
    axis-aligned Gaussian with σ(t) = sigma0 + sigma_rate · t per axis (m, m/s; t in s): fixed, not
    fitted. No parameters."""

    trainable = False
    reads_history_xy = True  # the fixed-frame ``Batch.hist_xy``, whatever the features' frame (export.py)
    maneuvers = False
    representation = "cartesian"
    output_dim = 2
    input_dim = 2
    # buffers (register_buffer in __init__)
    t: torch.Tensor
    sigma: torch.Tensor
    in_mean: torch.Tensor
    in_std: torch.Tensor
    weights: torch.Tensor

    def __init__(self, name: str = "cv", neighbourhood: Neighbourhood = "distance", motion: str = DEFAULT_METHOD,
                 sigma0: tuple[float, float] = (0.1, 0.2), sigma_rate: tuple[float, float] = (0.25, 1.0)) -> None:
        super().__init__()
        if motion not in MOTIONS:
            raise ValueError(f"unknown motion model {motion!r}; valid: {', '.join(MOTIONS)}")
        self.name = name
        self.neighbourhood: str = neighbourhood
        self.method = motion
        self.reads_ego_motion = motion == "speed"  # the speed and heading at t (export.py)
        self.config = ModelConfig(neighbourhood=neighbourhood, maneuvers=False)  # set by the registry entry
        t = torch.arange(1, FUT_LEN + 1, dtype=torch.float32) * MODEL_DT  # (25,) s
        sigma = torch.tensor(sigma0).view(1, 2) + torch.tensor(sigma_rate).view(1, 2) * t.view(-1, 1)
        self.register_buffer("t", t)
        self.register_buffer("sigma", sigma)  # (25, 2) m
        self.register_buffer("in_mean", torch.zeros(2))
        self.register_buffer("in_std", torch.ones(2))
        weights = ca_weights() if motion == "ca" else cv_weights(motion) if motion != "speed" else torch.zeros(0)
        self.register_buffer("weights", weights, persistent=False)  # derived from ``motion``

    def set_normalization(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Accepted for interface uniformity; a kinematic baseline does not use it."""
        mean, std = check_stats(mean, std, int(self.in_mean.numel()))
        self.in_mean.copy_(mean)
        self.in_std.copy_(std)

    def extrapolate(self, batch: Batch) -> torch.Tensor:
        """(B, 25, 2) the motion model's positions about O, metres."""
        if self.method == "speed":
            return speed_extrapolation_xy(batch.ego_speed, batch.ego_heading, self.t)
        if self.method == "ca":
            return constant_acceleration_xy(batch.hist_xy, self.t, self.weights)
        return constant_velocity_xy(batch.hist_xy, self.t, self.weights)

    def forward(self, batch: Batch, modes: str = "true") -> Prediction:
        if modes not in ("true", "all"):
            raise ValueError(f"modes must be one of ('true', 'all'), got {modes!r}")
        mean = self.extrapolate(batch)  # (B, 25, 2)
        b = mean.shape[0]
        tril = torch.diag_embed(self.sigma).to(mean.dtype).expand(b, -1, -1, -1)  # (B, 25, 2, 2)
        return Prediction("cartesian", mean.unsqueeze(1), tril.unsqueeze(1), mean.new_zeros(b, 1))
