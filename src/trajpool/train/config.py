"""``TrainConfig``: every knob of a training run, with the reference recipe (SPEC §6) as defaults.

Loaded as defaults ← TOML file (``configs/<variant>.toml``) ← ``key=value`` overrides
(``trajpool.config.load_config``); the resolved config is written beside the run (config.toml,
config.json) and inside every checkpoint. The feature options are one nested ``FeatureConfig``
(``features.d_lat=4``); their flat keys of older configs (``d_lat=4``) are aliases (``ALIASES``), in
overrides, TOML files and the configs stored in older checkpoints and config.json files alike.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Literal

from trajpool.config import from_dict, load_config
from trajpool.errors import TrajpoolError
from trajpool.features import MODEL_KEYS, OPTION_KEYS, FeatureConfig, feature_config_for, model_features

if TYPE_CHECKING:
    from trajpool.models.protocol import TrajectoryPredictor


@dataclass(frozen=True)
class TrainConfig:
    # --- what to train on, what to train -------------------------------------------------------
    data: str = ""  # path of a prepared dataset (``trajpool prepare``)
    model: str = "polar_vr"  # a name in trajpool.models.MODELS (slstm, csp, sgan, polar, polar_vr, vlstm)
    maneuvers: bool | None = None  # maneuver recognition module on/off; None = the model's default
    neighbourhood: str | None = None  # "grid" | "distance"; None = the model's default (SPEC §3)
    model_args: dict[str, Any] = field(default_factory=dict)  # extra create_model kwargs (sizes, …)
    out: str = "runs/run"  # run folder (config, metrics.jsonl, best.pt, last.pt)

    # --- features (must match at evaluation; stored in the checkpoint) ---------------------------
    features: FeatureConfig = field(default_factory=FeatureConfig)  # trajpool.features.FeatureConfig:
    # angle_encoding (φ as is, or (sin φ, cos φ); beyond the paper), vr (the radial velocity of
    # polar_vr, SPEC §4), d_lat / d_lon (m, half width / length of the distance neighbourhood: 1.5 lane
    # widths, 90 ft), frame (Cartesian inputs relative to the ego at t, the paper, or in a frame moving
    # along the road with its speed; beyond the paper). Its representation and neighbourhood are the
    # model's (model=, neighbourhood=), filled in when training starts (``features_for``)

    # --- optimisation (reference recipe) -------------------------------------------------------
    lr: float = 1e-3  # Adam learning rate
    weight_decay: float = 0.0  # Adam L2 weight decay
    batch_size: int = 128  # samples per optimizer step per process (DDP: global = batch_size × ranks)
    grad_clip: float = 10.0  # max gradient 2-norm; 0 disables clipping
    mse_epochs: int = 5  # phase 1: masked MSE of the position outputs (true maneuvers fed)
    nll_epochs: int = 3  # phase 2: masked NLL + maneuver cross-entropy
    maneuver_weight: float = 1.0  # weight of the maneuver cross-entropy in phase 2
    max_steps: int | None = None  # stop after this many optimizer steps in total (smoke runs); None = no limit
    lr_schedule: Literal["constant", "cosine", "cosine_run"] = "constant"  # the learning rate over the
    # steps (train/loop.py scheduled_lr): "constant" the paper; "cosine" from lr down to lr × lr_final
    # within each phase (each phase starts again at lr); "cosine_run" the same over the whole run
    lr_final: float = 0.1  # the learning rate at the end of a cosine schedule, as a fraction of lr
    ema_decay: float = 0.0  # the decay of an exponential moving average of the weights, which is what
    # validation, best.pt and so evaluation use (last.pt keeps the raw weights too, for --resume);
    # 0 = off, the paper (the weights as the last step left them)

    # --- data sampling -------------------------------------------------------------------------
    stride: int = 1  # use every k-th frame of the training split as a sample (histories stay at full rate)
    val_stride: int | None = None  # the same for validation; None = ``stride``
    min_future_s: float = 0.0  # train only on samples with at least this much future (s); 0 = any (references)
    seed: int = 0  # seeds torch, numpy, python and the per-epoch shuffles
    norm_samples: int = 4096  # training samples used for the input normalisation statistics
    prefetch: bool = True  # assemble the next batch in a background thread while the model trains

    # --- generalisation and class imbalance (beyond the paper; all off by default) ------------
    augment_mirror: float = 0.0  # probability that a training sample is mirrored left–right: x → −x
    # for ego and neighbours (histories, targets), headings θ → π − θ (so φ → π − φ, Vr unchanged),
    # the grid's left and right lane columns and the left/right labels swap (data/batch.py
    # TrainingBatches; drawn from (seed, epoch, step)); 0 = off, the paper
    augment_noise: float = 0.0  # σ (m) of Gaussian noise added per axis to every history point of the
    # ego (but its point at t, the origin) and of its neighbours in training batches, before the
    # features (r, φ, Vr) are computed; targets untouched (NGSIM's positions are noisy, the
    # simulator's exact); 0 = off, the paper
    augment_speed_noise: float = 0.0  # the largest σ (m/s) of Gaussian noise added to every recorded
    # speed of the histories (the ego's at t included: the speed anchor, the moving frame and Vr read
    # it), σ drawn per sample in [0, this]: recorded speeds can be differenced noisy positions; 0 = off
    maneuver_loss: Literal["ce", "weighted", "focal"] = "ce"  # the maneuver heads' loss (models/losses.py):
    # "ce" the paper's cross-entropy; "weighted" with inverse-frequency class weights of the training
    # split (lateral counts after the expected mirroring; recorded as class_weights in config.json and
    # in every checkpoint); "focal" −(1 − p_t)^γ log p_t
    focal_gamma: float = 2.0  # γ of maneuver_loss = "focal" (0 = plain cross-entropy)
    mse_space: Literal["model", "cartesian"] = "model"  # where the MSE phase measures the error: "model"
    # the prediction's own space (the paper; for the polar models (r m, φ rad), which adds m² to rad²);
    # "cartesian" metres (x, y), as evaluated (README "Measured and not adopted": a small gain for
    # Polar-Vr within the seeds' spread; its lateral modes stay collapsed)
    maneuvers_in_mse: bool = False  # train the maneuver heads in the MSE phase too (the recipe trains
    # them in the NLL phase only, so a short budget gives them one epoch); false = the paper
    oversample_lane_changes: float = 1.0  # lane-change training samples (lateral label left/right) are
    # drawn this many times as often as keep samples in each epoch's order (same steps per epoch), every
    # loss reweighted by the inverse sampling rate so that its expectation (and the mixture's calibration)
    # is the unweighted one (train/loop.py oversampled_order); 1 = off, the paper (each sample once an epoch)

    # --- validation, checkpoints, early stopping -----------------------------------------------
    patience: int = 3  # epochs without val-loss improvement before leaving the phase (0 = never)
    eval_batch_size: int = 512  # samples per validation batch
    log_every: int = 50  # steps between "step" lines in metrics.jsonl (and log lines off a terminal)
    checkpoint_every: int = 0  # steps between mid-epoch last.pt saves (resume after a crash); 0 = epoch ends only

    # --- hardware ------------------------------------------------------------------------------
    device: str = "cpu"  # "cpu" | "cuda" | "cuda:N"
    amp: bool = False  # bfloat16 autocast on CUDA (ignored on CPU)
    threads: int | None = None  # torch intra-op threads, kept as given; None = on CPU the available cores
    # (its share of them under DDP), fewer while other processes keep some busy (trajpool/threads.py)

    ALIASES: ClassVar[dict[str, str]] = {key: f"features.{key}" for key in OPTION_KEYS}  # the flat keys

    @property
    def epochs(self) -> int:
        return self.mse_epochs + self.nll_epochs

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TrainConfig":
        """A stored config (a checkpoint's ``config``, config.json's ``train``), older flat ones too."""
        return from_dict(cls, data)

    def features_for(self, model: TrajectoryPredictor) -> FeatureConfig:
        """The run's ``FeatureConfig``: ``features`` with the model's representation, neighbourhood and
        lane context. One given in ``features`` other than the default and the model's is refused
        (``model=``, ``neighbourhood=`` and ``model_args.lane_context=`` decide them)."""
        default = FeatureConfig()
        decided = model_features(model)
        for key in MODEL_KEYS:
            given, wanted = getattr(self.features, key), decided[key]
            if given not in (getattr(default, key), wanted):
                raise TrajpoolError(f"train config: features.{key}={given!r}, but model {model.name!r} takes "
                                    f"{key}={wanted!r}; the model decides it (choose it with model=, neighbourhood= or "
                                    "model_args.lane_context=)")
        return feature_config_for(model, self.features)

    def validate(self) -> None:
        """Raise ``ValueError`` for values that cannot work (caught by the CLI as a one-line error)."""
        checks = [
            (self.batch_size >= 1, "batch_size must be ≥ 1"),
            (self.lr > 0, "lr must be > 0"),
            (self.mse_epochs >= 0 and self.nll_epochs >= 0, "mse_epochs and nll_epochs must be ≥ 0"),
            (self.epochs >= 1, "at least one epoch (mse_epochs + nll_epochs ≥ 1)"),
            (self.stride >= 1, "stride must be ≥ 1"),
            (self.val_stride is None or self.val_stride >= 1, "val_stride must be ≥ 1"),
            (self.max_steps is None or self.max_steps >= 1, "max_steps must be ≥ 1"),
            (self.patience >= 0, "patience must be ≥ 0"),
            (self.grad_clip >= 0, "grad_clip must be ≥ 0"),
            (self.norm_samples >= 1, "norm_samples must be ≥ 1"),
            (self.checkpoint_every >= 0, "checkpoint_every must be ≥ 0"),
            (0 <= self.min_future_s <= 5, "min_future_s must be within [0, 5] s"),
            (0 <= self.augment_mirror <= 1, "augment_mirror is a probability, within [0, 1]"),
            (self.augment_noise >= 0, "augment_noise (σ in m) must be ≥ 0"),
            (self.augment_speed_noise >= 0, "augment_speed_noise (σ in m/s) must be ≥ 0"),
            (self.maneuver_loss in ("ce", "weighted", "focal"), "maneuver_loss must be ce, weighted or focal"),
            (self.focal_gamma >= 0, "focal_gamma must be ≥ 0"),
            (self.mse_space in ("model", "cartesian"), "mse_space must be model or cartesian"),
            (self.oversample_lane_changes > 0, "oversample_lane_changes must be > 0"),
            (self.lr_schedule in ("constant", "cosine", "cosine_run"),
             "lr_schedule must be constant, cosine or cosine_run"),
            (0 <= self.lr_final <= 1, "lr_final is a fraction of lr, within [0, 1]"),
            (0 <= self.ema_decay < 1, "ema_decay must be within [0, 1)"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"train config: {message}")


def split_epochs(total: int, mse_epochs: int = 5, nll_epochs: int = 3) -> tuple[int, int]:
    """``--epochs N``: keep the MSE:NLL ratio, at least one NLL epoch (so the variances and maneuver
    heads are trained): nll = max(1, round(N · nll/(mse+nll))), mse = N − nll.
    With the 5:3 recipe: 1 → (0, 1), 2 → (1, 1), 3 → (2, 1), 4 → (2, 2), 8 → (5, 3)."""
    if total < 1:
        raise ValueError("--epochs must be ≥ 1")
    ratio = nll_epochs / max(mse_epochs + nll_epochs, 1)
    nll = min(total, max(1, int(total * ratio + 0.5)))
    return total - nll, nll


def load_train_config(path: str | None = None, overrides: list[str] | None = None) -> TrainConfig:
    cfg = load_config(TrainConfig, path, overrides or [])
    cfg.validate()
    return cfg


def to_toml(d: dict[str, Any]) -> str:
    """A flat-or-one-level-nested dict as TOML (written beside the run; None values are omitted)."""
    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'

    lines, tables = [], []
    for k, v in d.items():
        if v is None:
            continue
        if isinstance(v, dict):
            tables.append((k, v))
        else:
            lines.append(f"{k} = {value(v)}")
    for k, v in tables:
        lines.append(f"\n[{k}]")
        lines.extend(f"{kk} = {value(vv)}" for kk, vv in v.items() if vv is not None)
    return "\n".join(lines) + "\n"
