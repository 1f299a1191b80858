"""``TrainConfig``: every knob of a training run, with the paper's recipe (docs/reference.md §6) as defaults.

Loaded as defaults ← TOML file (a recipe: ``configs/paper/``, ``configs/trajpool/``) ← ``key=value``
overrides (``trajpool.config.load_config``); the resolved config is written beside the run (config.toml,
config.json) and inside every checkpoint. The model's architecture is one nested ``ModelConfig``
(``model_args.enc_dim=128``; ``maneuvers=`` and ``neighbourhood=`` are aliases of its fields), the
feature options one nested ``FeatureConfig`` (``features.d_lat=4``; the flat keys of older configs,
``d_lat=4``, are aliases): ``ALIASES``, read in overrides, TOML files and stored configs alike. Options
that were measured and removed (``trajpool.removed``, docs/ablations.md) are refused by name.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Mapping

from trajpool.config import from_dict, load_config
from trajpool.errors import TrajpoolError
from trajpool.features import MODEL_KEYS, OPTION_KEYS, FeatureConfig, feature_config_for, model_features
from trajpool.models.config import ModelConfig
from trajpool.removed import FEATURE_REMOVED, TRAIN_REMOVED

if TYPE_CHECKING:
    from trajpool.models.protocol import TrajectoryPredictor


@dataclass(frozen=True)
class TrainConfig:
    # --- what to train on, what to train -------------------------------------------------------
    data: str = ""  # path of a prepared dataset (``trajpool prepare``)
    model: str = "polar_vr"  # a name in trajpool.models.MODELS (slstm, csp, sgan, polar, polar_vr, vlstm)
    model_args: ModelConfig = field(default_factory=ModelConfig)  # the architecture (models/config.py):
    # neighbourhood and maneuvers (None = the model's default), sizes, anchor, lane_context, output_space
    out: str = "runs/run"  # run folder (config, metrics.jsonl, best.pt, last.pt)

    # --- features (must match at evaluation; stored in the checkpoint) ---------------------------
    features: FeatureConfig = field(default_factory=FeatureConfig)  # trajpool.features.FeatureConfig:
    # d_lat / d_lon (m, half width / length of the distance neighbourhood: 1.5 lane widths, 90 ft) and
    # frame (Cartesian inputs relative to the ego at t, the paper, or in a frame moving along the road
    # with its speed). Its representation, neighbourhood and lane context are the model's, filled in
    # when training starts (``features_for``)

    # --- optimisation (the paper's recipe) ------------------------------------------------------
    lr: float = 1e-3  # Adam learning rate
    weight_decay: float = 0.0  # Adam L2 weight decay
    batch_size: int = 128  # samples per optimizer step per process (DDP: global = batch_size × ranks)
    grad_clip: float = 10.0  # max gradient 2-norm; 0 disables clipping
    mse_epochs: int = 5  # phase 1: masked MSE of the position outputs (true maneuvers fed)
    nll_epochs: int = 3  # phase 2: masked NLL + maneuver cross-entropy
    maneuver_weight: float = 1.0  # weight of the maneuver cross-entropy
    maneuvers_in_mse: bool = False  # train the maneuver heads in the MSE phase too (trajpool's recipe;
    # the paper trains them in the NLL phase only, which gives them one epoch on a short budget)
    max_steps: int | None = None  # stop after this many optimizer steps in total (smoke runs); None = no limit

    # --- data sampling -------------------------------------------------------------------------
    stride: int = 1  # use every k-th frame of the training split as a sample (histories stay at full rate)
    val_stride: int | None = None  # the same for validation; None = ``stride``
    seed: int = 0  # seeds torch, numpy, python and the per-epoch shuffles
    norm_samples: int = 4096  # training samples used for the input normalisation statistics
    prefetch: bool = True  # assemble the next batch in a background thread while the model trains

    # --- validation, checkpoints, early stopping -----------------------------------------------
    patience: int = 3  # epochs without val-loss improvement before leaving the phase (0 = never)
    eval_batch_size: int = 512  # samples per validation batch
    log_every: int = 50  # steps between "step" lines in metrics.jsonl (and log lines off a terminal)
    checkpoint_every: int = 0  # steps between mid-epoch last.pt saves (resume after a crash); 0 = epoch ends only

    # --- hardware ------------------------------------------------------------------------------
    device: str = "cpu"  # "cpu" | "cuda" | "cuda:N"
    amp: bool = False  # bfloat16 autocast on CUDA (ignored on CPU)
    threads: int | None = None  # torch intra-op threads, kept as given; None = on CPU the available cores
    # (its share of them under DDP), fewer while other processes keep some busy (trajpool/runtime.py)

    ALIASES: ClassVar[dict[str, str]] = {**{key: f"features.{key}" for key in (*OPTION_KEYS, *FEATURE_REMOVED)},
                                         "maneuvers": "model_args.maneuvers",
                                         "neighbourhood": "model_args.neighbourhood"}
    REMOVED: ClassVar[Mapping[str, Any]] = TRAIN_REMOVED  # measured and removed (docs/ablations.md)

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
            (self.weight_decay >= 0, "weight_decay must be ≥ 0"),
            (self.maneuver_weight >= 0, "maneuver_weight must be ≥ 0"),
            (self.norm_samples >= 1, "norm_samples must be ≥ 1"),
            (self.checkpoint_every >= 0, "checkpoint_every must be ≥ 0"),
            (self.eval_batch_size >= 1, "eval_batch_size must be ≥ 1"),
            (self.log_every >= 0, "log_every must be ≥ 0"),
            (self.threads is None or self.threads >= 1, "threads must be ≥ 1"),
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
