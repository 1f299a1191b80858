"""The encoder–decoder shared by every pooling strategy (docs/reference.md §5).

forward(batch, modes):
  ego + valid neighbours ──(normalise, Linear d_in→32, LeakyReLU, ONE shared LSTM 32→64)──► last hidden
  neighbours' hidden ──► pooling (B, P);  ego hidden ──► Linear 64→32 + LeakyReLU (B, 32)
  encoding = [pooling, ego dyn (, lane context)] ──► maneuver heads (lat 3, lon 3) when ``maneuvers``
  decoder input = encoding (+ one-hot lat, lon) repeated over 25 steps ──► LSTM →128 ──► Linear → raw
  raw ──► distribution (bivariate 5 / trivariate 9 params per step) in the output representation.

Output conditioning: means are ``raw · out_scale + offset`` and σ's are ``exp(raw) · out_scale``, with
the output representation's fixed scale (``features.representations``), so the last layer works with
O(1) numbers although positions reach ~150 m at 5 s.

``anchor="speed"`` (trajpool's recipe) replaces the fixed offset by the extrapolation of the recorded
speed at t along the (causal) heading at t, in the output representation ((x, y), (r, φ), or (r, φ,
Vr = 0)): the network then learns the correction to a kinematic guess instead of the whole trajectory,
which is what lets a CPU budget of a few thousand steps beat the physics baselines (docs/ablations.md).

``lane_context=True`` adds the ego's lane context at t (``Batch.ego_context``: its offset from its lane
centre, the lanes to its left and right, here and in the next 100 m; ``data/lanes.py``) to the
encoding, through Linear 9→16 + LeakyReLU: the maneuver heads and the decoder then see where on the
road the ego is, which the ego-relative inputs cannot show.

``output_space="cartesian"`` (changes only the polar models; trajpool's recipe for Polar) predicts the
mixture in Cartesian metres about O while the inputs and the pooling stay polar: in (r, φ) a lane
change is an angle that shrinks as 1/r with the range, and both training losses weigh it in rad.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from trajpool.constants import FUT_LEN, LAT_NAMES, LON_NAMES, MODEL_DT, NUM_MODES
from trajpool.data.batch_types import Batch
from trajpool.data.lanes import CONTEXT_DIM as LANE_CONTEXT_DIM
from trajpool.features.representations import representation as get_representation
from trajpool.models import distributions as dist
from trajpool.models.config import ModelConfig
from trajpool.models.lstm import lstm_constant_input, lstm_constant_input_inference, lstm_last_hidden
from trajpool.models.normalization import check_stats
from trajpool.models.pooling import POOLINGS, PoolingInput, pooling_options
from trajpool.models.prediction import Prediction

MODE_SELECTIONS = ("true", "all")


def _all_mode_onehots() -> torch.Tensor:
    """(9, 6) one-hot [lat | lon] for mode m = lat*3 + lon."""
    lat = torch.arange(NUM_MODES) // len(LON_NAMES)
    lon = torch.arange(NUM_MODES) % len(LON_NAMES)
    return torch.cat((F.one_hot(lat, len(LAT_NAMES)), F.one_hot(lon, len(LON_NAMES))), dim=1).float()


class TrajectoryModel(nn.Module):
    """One encoder–decoder; the pooling is chosen by name (``POOLINGS``), the sizes and switches by a
    resolved ``ModelConfig`` (``models/zoo.py`` fills its defaults)."""

    trainable = True
    # buffers (register_buffer in __init__)
    in_mean: torch.Tensor
    in_std: torch.Tensor
    out_scale: torch.Tensor
    out_offset: torch.Tensor
    mode_onehots: torch.Tensor
    fut_t: torch.Tensor

    def __init__(self, name: str, pooling: str, representation: str, config: ModelConfig) -> None:
        super().__init__()
        if config.neighbourhood is None or config.maneuvers is None:
            raise ValueError("TrajectoryModel needs a resolved ModelConfig (create_model fills neighbourhood "
                             "and maneuvers)")
        self.name = name
        self.config = config
        self.representation = representation
        self.neighbourhood: str = config.neighbourhood
        self.maneuvers = bool(config.maneuvers)
        self.lane_context = bool(config.lane_context)
        self.anchor = config.anchor
        self.output_space = config.output_space
        rep = get_representation(representation)
        self.input_dim = rep.input_dim
        # the space of the predicted distribution: the inputs' (the paper) or Cartesian metres
        out = rep if config.output_space == "native" else get_representation("cartesian")
        self.output_representation = out.name
        self.output_dim = out.output_dim

        self.register_buffer("in_mean", torch.zeros(self.input_dim))
        self.register_buffer("in_std", torch.ones(self.input_dim))
        self.register_buffer("out_scale", torch.tensor(out.output_scale, dtype=torch.float32))
        self.register_buffer("out_offset", torch.tensor(out.output_offset))
        self.register_buffer("mode_onehots", _all_mode_onehots(), persistent=False)
        self.register_buffer("fut_t", torch.arange(1, FUT_LEN + 1, dtype=torch.float32) * MODEL_DT, persistent=False)

        self.embed = nn.Linear(self.input_dim, config.embed_dim)
        self.encoder = nn.LSTM(config.embed_dim, config.enc_dim, batch_first=True)
        self.dyn = nn.Linear(config.enc_dim, config.dyn_dim)
        options = {k: v for k in pooling_options(pooling) if (v := getattr(config, k)) is not None}
        self.pooling = POOLINGS.get(pooling)(config.enc_dim, self.input_dim, **options)
        enc_out = self.pooling.out_dim + config.dyn_dim
        if self.lane_context:
            self.context = nn.Linear(LANE_CONTEXT_DIM, config.context_dim)
            enc_out += config.context_dim
        if self.maneuvers:
            self.lat_head = nn.Linear(enc_out, len(LAT_NAMES))
            self.lon_head = nn.Linear(enc_out, len(LON_NAMES))
        dec_in = enc_out + (len(LAT_NAMES) + len(LON_NAMES) if self.maneuvers else 0)
        self.decoder = nn.LSTM(dec_in, config.dec_dim, batch_first=True)
        self.out = nn.Linear(config.dec_dim, dist.NUM_PARAMS[self.output_dim])

    # -- normalisation ---------------------------------------------------------------------------
    def set_normalization(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Input feature statistics (F,), e.g. from ``normalization.feature_stats``; stored as buffers."""
        mean, std = check_stats(mean, std, self.input_dim)
        self.in_mean.copy_(mean)
        self.in_std.copy_(std)

    # -- forward ---------------------------------------------------------------------------------
    def _check(self, batch: Batch) -> None:
        if batch.representation != self.representation or batch.hist.shape[-1] != self.input_dim:
            raise ValueError(f"model {self.name!r} expects {self.representation} inputs with {self.input_dim} "
                             f"channels; got a {batch.representation} batch with {batch.hist.shape[-1]}")

    def encode(self, batch: Batch) -> torch.Tensor:
        """(B, P + dyn_dim [+ context_dim]) encoding; the LSTM runs once over ego + valid neighbours."""
        self._check(batch)
        b = batch.hist.shape[0]
        k = batch.nbr_mask.shape[1]
        uses_nbrs = self.pooling.uses_neighbours and k > 0
        seq = batch.hist  # (B + N, 16, F): the ego's first, then the valid neighbours'
        if uses_nbrs:
            flat_idx = batch.nbr_mask.reshape(-1).nonzero().squeeze(1)  # (N,) valid neighbour slots
            seq = torch.cat((seq, batch.nbr_hist.reshape(b * k, *batch.nbr_hist.shape[2:]).index_select(0, flat_idx)),
                            dim=0)
        x = (seq - self.in_mean) / self.in_std
        cpu_train = torch.is_grad_enabled() and batch.hist.device.type == "cpu" and not torch.is_autocast_enabled("cpu")
        if cpu_train:  # CPU training: models/lstm.py's hand-written backward, on (16, E, B + N)
            x_t = x.permute(1, 2, 0)  # (16, F, n)
            w = self.embed.weight.unsqueeze(0).expand(x_t.shape[0], -1, -1)
            emb = F.leaky_relu(torch.baddbmm(self.embed.bias.view(1, -1, 1), w, x_t), 0.1)
            h = lstm_last_hidden(self.encoder, emb)  # (B + N, H)
        else:  # inference (oneDNN's forward is 2× faster here), CUDA, bf16 autocast: the fused kernel
            h = self.encoder(F.leaky_relu(self.embed(x), 0.1))[1][0][-1]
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
        # the recorded speed along the heading at t: no lag, no position noise
        h = batch.ego_heading.view(-1, 1, 1)
        direction = torch.cat((torch.cos(h), torch.sin(h)), dim=2)  # (B, 1, 2)
        cv_xy = batch.ego_speed.view(-1, 1, 1) * self.fut_t.view(1, -1, 1) * direction  # (B, 25, 2) m
        if self.output_representation == "cartesian":
            return cv_xy
        off = get_representation(self.output_representation).from_xy(cv_xy, batch.ego_heading.view(-1, 1))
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
