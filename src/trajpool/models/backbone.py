"""The encoder–decoder shared by every pooling strategy (SPEC §5).

forward(batch, modes):
  ego + valid neighbours ──(normalise, Linear d_in→32, LeakyReLU, ONE shared LSTM 32→64)──► last hidden
  neighbours' hidden ──► pooling (B, P);  ego hidden ──► Linear 64→32 + LeakyReLU (B, 32)
  encoding = [pooling, ego dyn] ──► maneuver heads (lat 3, lon 3) when ``maneuvers``
  decoder input = encoding (+ one-hot lat, lon) repeated over 25 steps ──► LSTM →128 ──► Linear → raw
  raw ──► distribution (bivariate 5 / trivariate 9 params per step) in the representation's units.

Output conditioning: means are ``raw · out_scale + out_offset`` and σ's are ``exp(raw) · out_scale``,
with a fixed per-channel scale (default ``DEFAULT_OUTPUT_SCALE``), so the last layer works with O(1)
numbers although positions reach ~150 m at 5 s; the offset π/2 on φ is "straight ahead".

``anchor="cv"`` (beyond the paper) replaces the fixed offset by the constant-velocity extrapolation of
the ego's history (the ``cv`` baseline's noise-filtered estimate, ``baselines.DEFAULT_METHOD``), expressed
in the model's output space ((x, y), (r, φ), or (r, φ, Vr = 0)): the network then learns the
correction to a kinematic guess instead of the whole trajectory, which is what lets a CPU budget of a
few thousand steps beat the constant-velocity baseline. ``anchor="speed"`` extrapolates the recorded
speed at t along the (causal) heading at t instead: no filter lag when the speed changes, no
position-difference noise (measured in the README's generalisation section). ``"none"`` (default) is
the paper's parameterisation.

``lane_context=True`` (beyond the paper) adds the ego's lane context at t (``Batch.ego_context``: its
offset from its lane centre, the lanes to its left and right, here and in the next 100 m;
``data/lanes.py``) to the encoding, through Linear 9→16 + LeakyReLU: the maneuver heads and the decoder
then see where on the road the ego is, which the ego-relative inputs cannot show.

``ego_input="cartesian"`` (beyond the paper; polar models only) feeds the ego's own history to the shared
encoder in Cartesian metres about O (``"moving"``: in the frame moving with its longitudinal speed at t,
``FeatureConfig``'s ``frame="moving"``; ``"lateral"``: its own (r, φ[, Vr]) and its lateral position x),
through its own embedding and normalisation; the neighbours stay in (r, φ[, Vr]).
Why: about O every ego history point lies behind (φ ≈ −π/2), so a lateral drift of 0.5 m moves φ by
~0.01 rad against a per-channel std of 1.5 rad set by the neighbours all around: the ego's lateral
motion is all but invisible to the polar encoder (measured in the README's generalisation section).

``output_space="cartesian"`` (beyond the paper; changes only the polar models) predicts the mixture in
Cartesian metres about O, as the Cartesian models do, while the inputs and the pooling stay polar. Why: a
mode's lateral offset in (r, φ) is an angle, so the same lane change is a φ shift that shrinks as 1/r with
the range the vehicle covers, and both training losses weigh it in rad (the paper's MSE adds m² to rad²);
in metres a lane change is about one lane width sideways at every speed.
"""

from __future__ import annotations

import math
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from trajpool.constants import FUT_LEN, HIST_LEN, LAT_NAMES, LON_NAMES, MODEL_DT, NUM_MODES
from trajpool.data.batch_types import Batch
from trajpool.data.lanes import CONTEXT_DIM as LANE_CONTEXT_DIM
from trajpool.features import cart_to_polar, input_dim, output_dim
from trajpool.models import distributions as dist
from trajpool.models.baselines import DEFAULT_METHOD, constant_velocity_xy, cv_weights
from trajpool.models.lstm import lstm_constant_input, lstm_constant_input_inference, lstm_last_hidden
from trajpool.models.normalization import check_stats
from trajpool.models.pooling import POOLINGS, PoolingInput
from trajpool.models.prediction import Prediction

DEFAULT_OUTPUT_SCALE = {"cartesian": (1.0, 10.0), "polar": (10.0, 0.1), "polar_vr": (10.0, 0.1, 1.0)}
DEFAULT_OUTPUT_OFFSET = {"cartesian": (0.0, 0.0), "polar": (0.0, math.pi / 2), "polar_vr": (0.0, math.pi / 2, 0.0)}
NEIGHBOURHOODS = ("grid", "distance")
ANCHORS = ("none", "cv", "speed")
EGO_INPUTS = ("native", "cartesian", "moving", "lateral")
OUTPUT_SPACES = ("native", "cartesian")
MODE_SELECTIONS = ("true", "all")


def _all_mode_onehots() -> torch.Tensor:
    """(9, 6) one-hot [lat | lon] for mode m = lat*3 + lon."""
    lat = torch.arange(NUM_MODES) // len(LON_NAMES)
    lon = torch.arange(NUM_MODES) % len(LON_NAMES)
    return torch.cat((F.one_hot(lat, len(LAT_NAMES)), F.one_hot(lon, len(LON_NAMES))), dim=1).float()


def _head(in_dim: int, classes: int, hidden: int) -> nn.Module:
    """A maneuver head: the paper's Linear, or (``hidden`` > 0, beyond the paper) Linear → LeakyReLU →
    Linear, so that the classes need not be linearly separable in the encoding."""
    if hidden < 0:
        raise ValueError(f"maneuver_hidden must be ≥ 0, got {hidden}")
    if hidden == 0:
        return nn.Linear(in_dim, classes)
    return nn.Sequential(nn.Linear(in_dim, hidden), nn.LeakyReLU(0.1), nn.Linear(hidden, classes))


class TrajectoryModel(nn.Module):
    """One encoder–decoder; the pooling is chosen by name (``POOLINGS``)."""

    trainable = True
    # buffers (register_buffer in __init__)
    in_mean: torch.Tensor
    in_std: torch.Tensor
    out_scale: torch.Tensor
    out_offset: torch.Tensor
    mode_onehots: torch.Tensor
    fut_t: torch.Tensor
    hist_t: torch.Tensor
    ego_mean: torch.Tensor  # ego_input other than "native" only
    ego_std: torch.Tensor
    cv_weights: torch.Tensor

    def __init__(self, name: str, pooling: str, representation: str = "cartesian",
                 neighbourhood: str = "distance", maneuvers: bool = False, angle_encoding: str = "raw",
                 embed_dim: int = 32, enc_dim: int = 64, dyn_dim: int = 32, dec_dim: int = 128,
                 output_scale: list[float] | tuple[float, ...] | None = None,
                 pooling_args: dict[str, Any] | None = None, anchor: str = "none",
                 lane_context: bool = False, context_dim: int = 16, maneuver_hidden: int = 0,
                 ego_input: str = "native", output_space: str = "native") -> None:
        super().__init__()
        if output_space not in OUTPUT_SPACES:
            raise ValueError(f"unknown output_space {output_space!r}; valid: {', '.join(OUTPUT_SPACES)}")
        if anchor not in ANCHORS:
            raise ValueError(f"unknown anchor {anchor!r}; valid: {', '.join(ANCHORS)}")
        if ego_input not in EGO_INPUTS:
            raise ValueError(f"unknown ego_input {ego_input!r}; valid: {', '.join(EGO_INPUTS)}")
        if ego_input != "native" and representation == "cartesian":
            raise ValueError(f"ego_input={ego_input!r} is for the polar models: a Cartesian model sees the ego's "
                             "history in Cartesian metres already (its frame: FeatureConfig.frame)")
        self.anchor = anchor
        self.ego_input = ego_input
        if neighbourhood not in NEIGHBOURHOODS:
            raise ValueError(f"unknown neighbourhood {neighbourhood!r}; valid: {', '.join(NEIGHBOURHOODS)}")
        if angle_encoding not in ("raw", "sincos"):
            raise ValueError(f"unknown angle_encoding {angle_encoding!r}; valid: raw, sincos")
        self.name = name
        self.representation = representation
        self.neighbourhood = neighbourhood
        self.maneuvers = bool(maneuvers)
        self.angle_encoding = angle_encoding
        self.lane_context = bool(lane_context)
        self.input_dim = input_dim(representation, angle_encoding)
        self.output_space = output_space
        # the space of the predicted distribution: the inputs' (the paper) or Cartesian metres (see output_space)
        self.output_representation = representation if output_space == "native" else "cartesian"
        self.output_dim = output_dim(self.output_representation)
        self.config: dict[str, Any] = {}  # set by the registry entry (the constructor arguments)

        out_rep = self.output_representation
        scale = tuple(output_scale) if output_scale is not None else DEFAULT_OUTPUT_SCALE[out_rep]
        if len(scale) != self.output_dim or any(s <= 0 for s in scale):
            raise ValueError(f"output_scale needs {self.output_dim} positive numbers, got {list(scale)}")
        self.register_buffer("in_mean", torch.zeros(self.input_dim))
        self.register_buffer("in_std", torch.ones(self.input_dim))
        self.register_buffer("out_scale", torch.tensor(scale, dtype=torch.float32))
        self.register_buffer("out_offset", torch.tensor(DEFAULT_OUTPUT_OFFSET[out_rep]))
        self.register_buffer("mode_onehots", _all_mode_onehots(), persistent=False)
        self.register_buffer("fut_t", torch.arange(1, FUT_LEN + 1, dtype=torch.float32) * MODEL_DT, persistent=False)
        self.register_buffer("hist_t", torch.arange(1 - HIST_LEN, 1, dtype=torch.float32) * MODEL_DT,
                             persistent=False)  # (16,) s, −3.0 … 0
        self.register_buffer("cv_weights", cv_weights(DEFAULT_METHOD), persistent=False)  # anchor="cv"

        self.embed = nn.Linear(self.input_dim, embed_dim)
        if self.ego_input != "native":  # the ego's own embedding of its history (see ego_input)
            ego_dim = self.input_dim + 1 if self.ego_input == "lateral" else 2
            self.register_buffer("ego_mean", torch.zeros(ego_dim))
            self.register_buffer("ego_std", torch.ones(ego_dim))
            self.ego_embed = nn.Linear(ego_dim, embed_dim)
        self.encoder = nn.LSTM(embed_dim, enc_dim, batch_first=True)
        self.dyn = nn.Linear(enc_dim, dyn_dim)
        self.pooling = POOLINGS.get(pooling)(enc_dim, self.input_dim, **(pooling_args or {}))
        enc_out = self.pooling.out_dim + dyn_dim
        if self.lane_context:
            self.context = nn.Linear(LANE_CONTEXT_DIM, context_dim)
            enc_out += context_dim
        if self.maneuvers:
            self.lat_head = _head(enc_out, len(LAT_NAMES), maneuver_hidden)
            self.lon_head = _head(enc_out, len(LON_NAMES), maneuver_hidden)
        dec_in = enc_out + (len(LAT_NAMES) + len(LON_NAMES) if self.maneuvers else 0)
        self.decoder = nn.LSTM(dec_in, dec_dim, batch_first=True)
        self.out = nn.Linear(dec_dim, dist.NUM_PARAMS[self.output_dim])

    # -- normalisation ---------------------------------------------------------------------------
    def set_normalization(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Input feature statistics (F,), e.g. from ``normalization.feature_stats``; stored as buffers."""
        mean, std = check_stats(mean, std, self.input_dim)
        self.in_mean.copy_(mean)
        self.in_std.copy_(std)

    def ego_xy(self, batch: Batch) -> torch.Tensor:
        """The ego's history as its own embedding reads it: (B, 16, 2) metres about O (``ego_input=
        "cartesian"``), or with y in the frame moving with its longitudinal speed at t (``"moving"``:
        y_j − v_y(t)·(t_j − t), x unchanged); (B, 16, F + 1) its features and x (``"lateral"``)."""
        if self.ego_input == "cartesian":
            return batch.hist_xy
        if self.ego_input == "lateral":
            return torch.cat((batch.hist, batch.hist_xy[..., :1]), dim=2)
        v_y = batch.ego_speed * torch.sin(batch.ego_heading)  # (B,)
        shift = torch.stack((torch.zeros_like(self.hist_t).expand(v_y.shape[0], -1),
                             v_y.unsqueeze(1) * self.hist_t), dim=2)
        return batch.hist_xy - shift

    def set_ego_normalization(self, batch: Batch) -> None:
        """The ego inputs' statistics from a training batch (any ``ego_input`` but "native")."""
        xy = self.ego_xy(batch)
        xy = xy.reshape(-1, xy.shape[-1]).double()
        mean, std = check_stats(xy.mean(0), xy.std(0, unbiased=False).clamp_min(1e-3), xy.shape[-1])
        self.ego_mean.copy_(mean)
        self.ego_std.copy_(std)

    # -- forward ---------------------------------------------------------------------------------
    def _check(self, batch: Batch) -> None:
        if batch.representation != self.representation or batch.hist.shape[-1] != self.input_dim:
            raise ValueError(f"model {self.name!r} expects {self.representation} inputs with {self.input_dim} "
                             f"channels (angle_encoding={self.angle_encoding}); got a {batch.representation} "
                             f"batch with {batch.hist.shape[-1]}")

    def encode(self, batch: Batch) -> torch.Tensor:
        """(B, P + dyn_dim [+ context_dim]) encoding; the LSTM runs once over ego + valid neighbours."""
        self._check(batch)
        b = batch.hist.shape[0]
        k = batch.nbr_mask.shape[1]
        uses_nbrs = self.pooling.uses_neighbours and k > 0
        # (sequences, embedding): the ego's first, then the valid neighbours' (B + N, 16, F)
        if self.ego_input != "native":
            parts = [((self.ego_xy(batch) - self.ego_mean) / self.ego_std, self.ego_embed)]
            seqs = []
        else:
            parts, seqs = [], [batch.hist]
        if uses_nbrs:
            flat_idx = batch.nbr_mask.reshape(-1).nonzero().squeeze(1)  # (N,) valid neighbour slots
            seqs.append(batch.nbr_hist.reshape(b * k, *batch.nbr_hist.shape[2:]).index_select(0, flat_idx))
        if seqs:
            seq = torch.cat(seqs, dim=0) if len(seqs) > 1 else seqs[0]
            parts.append(((seq - self.in_mean) / self.in_std, self.embed))
        cpu_train = torch.is_grad_enabled() and batch.hist.device.type == "cpu" and not torch.is_autocast_enabled("cpu")
        if cpu_train:  # CPU training: models/lstm.py's hand-written backward, on (16, E, B + N)
            embs = []
            for x, layer in parts:
                x_t = x.permute(1, 2, 0)  # (16, F, n)
                w = layer.weight.unsqueeze(0).expand(x_t.shape[0], -1, -1)
                embs.append(F.leaky_relu(torch.baddbmm(layer.bias.view(1, -1, 1), w, x_t), 0.1))
            h = lstm_last_hidden(self.encoder, torch.cat(embs, dim=2) if len(embs) > 1 else embs[0])  # (B + N, H)
        else:  # inference (oneDNN's forward is 2× faster here), CUDA, bf16 autocast: the fused kernel
            embs = [F.leaky_relu(layer(x), 0.1) for x, layer in parts]
            h = self.encoder(torch.cat(embs, dim=0) if len(embs) > 1 else embs[0])[1][0][-1]
        ego_dyn = F.leaky_relu(self.dyn(h[:b]), 0.1)
        if uses_nbrs:
            hid = h.shape[1]
            nbr_h = h.new_zeros(b * k, hid).index_copy(0, flat_idx, h[b:]).view(b, k, hid)
            nbr_pos = (batch.nbr_hist[:, :, -1, :] - self.in_mean) / self.in_std
        else:
            nbr_h = h.new_zeros(b, k, h.shape[1])
            nbr_pos = batch.nbr_hist[:, :, -1, :]
        pooled = self.pooling(PoolingInput(nbr_h, batch.nbr_mask, batch.nbr_cell, nbr_pos))
        if not self.lane_context:
            return torch.cat((pooled, ego_dyn), dim=1)
        if batch.ego_context is None:
            raise ValueError(f"model {self.name!r} takes the lane context (lane_context=True), but the batch has "
                             "none: assemble it with FeatureConfig(lane_context=True) (feature_config_for(model))")
        ctx = F.leaky_relu(self.context(batch.ego_context.to(pooled.dtype)), 0.1)
        return torch.cat((pooled, ego_dyn, ctx), dim=1)

    def output_offset(self, batch: Batch) -> torch.Tensor:
        """(B, 25, D) or (D,): what the scaled network output is added to (see ``anchor``)."""
        if self.anchor == "none":
            return self.out_offset
        if self.anchor == "speed":  # the recorded speed along the heading at t: no lag, no position noise
            h = batch.ego_heading.view(-1, 1, 1)
            direction = torch.cat((torch.cos(h), torch.sin(h)), dim=2)  # (B, 1, 2)
            cv_xy = batch.ego_speed.view(-1, 1, 1) * self.fut_t.view(1, -1, 1) * direction  # (B, 25, 2) m
        else:
            cv_xy = constant_velocity_xy(batch.hist_xy, self.fut_t, self.cv_weights)  # (B, 25, 2) m
        if self.output_representation == "cartesian":
            return cv_xy
        off = cart_to_polar(cv_xy, batch.ego_heading.view(-1, 1))  # (B, 25, 2) (r, φ)
        if self.output_dim == 3:
            off = torch.cat((off, off.new_zeros(*off.shape[:-1], 1)), dim=-1)  # Vr = 0 at constant velocity
        return off

    def decode(self, dec_in: torch.Tensor, offset: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, E) decoder inputs → mean (N, 25, D), scale_tril (N, 25, D, D); ``offset`` (N, 25, D) or
        (D,) defaults to the fixed ``out_offset``."""
        cpu = dec_in.device.type == "cpu"
        if cpu and torch.is_grad_enabled():  # CPU training: the hand-written backward (models/lstm.py)
            raw = self.out(lstm_constant_input(self.decoder, dec_in, FUT_LEN))  # (N, 25, P)
        elif cpu and not torch.is_autocast_enabled("cpu"):  # CPU inference: input projection once, not at
            # each of the 25 steps (half the FLOPs); 30 % faster than oneDNN's fused LSTM at 64 agents × 9 modes
            raw = lstm_constant_input_inference(self.decoder, self.out, dec_in, FUT_LEN)
        else:  # CUDA (cuDNN), and bf16 autocast on CPU (oneDNN's fused bf16 LSTM is faster at these sizes)
            raw = self.out(self.decoder(dec_in.unsqueeze(1).expand(-1, FUT_LEN, -1))[0])
        return dist.from_raw(raw, self.output_dim, self.out_scale, self.out_offset if offset is None else offset)

    def forward(self, batch: Batch, modes: str = "true") -> Prediction:
        """``modes="true"``: M = 1, conditioned on the batch's true lat/lon when ``maneuvers``;
        ``modes="all"``: M = 9 (all combinations in one batched pass, mode = lat*3 + lon) with
        log_weights = log P(lat) + log P(lon) when ``maneuvers``, else M = 1."""
        if modes not in MODE_SELECTIONS:
            raise ValueError(f"modes must be one of {MODE_SELECTIONS}, got {modes!r}")
        enc = self.encode(batch)
        b = enc.shape[0]
        offset = self.output_offset(batch)
        lat_logits = lon_logits = None
        if not self.maneuvers:
            mean, tril = self.decode(enc, offset)
            log_w = enc.new_zeros(b, 1)
            m = 1
        else:
            lat_logits, lon_logits = self.lat_head(enc), self.lon_head(enc)
            if modes == "true":
                onehot = torch.cat((F.one_hot(batch.lat, len(LAT_NAMES)),
                                    F.one_hot(batch.lon, len(LON_NAMES))), dim=1).to(enc.dtype)
                mean, tril = self.decode(torch.cat((enc, onehot), dim=1), offset)
                log_w = enc.new_zeros(b, 1)
                m = 1
            else:
                m = NUM_MODES
                onehots = self.mode_onehots.to(enc.dtype).unsqueeze(0).expand(b, -1, -1)  # (B, 9, 6)
                dec_in = torch.cat((enc.unsqueeze(1).expand(-1, m, -1), onehots), dim=2)  # (B, 9, E+6)
                if offset.dim() == 3:  # per-sample anchor, repeated for the 9 modes (sample-major)
                    offset = offset.unsqueeze(1).expand(-1, m, -1, -1).reshape(b * m, *offset.shape[1:])
                mean, tril = self.decode(dec_in.reshape(b * m, -1), offset)
                lp_lat = F.log_softmax(lat_logits, dim=1)
                lp_lon = F.log_softmax(lon_logits, dim=1)
                log_w = (lp_lat.unsqueeze(2) + lp_lon.unsqueeze(1)).reshape(b, m)  # lat*3 + lon
        d = self.output_dim
        return Prediction(self.output_representation, mean.view(b, m, FUT_LEN, d), tril.view(b, m, FUT_LEN, d, d),
                          log_w, lat_logits, lon_logits)
