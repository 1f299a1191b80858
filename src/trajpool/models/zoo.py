"""The registered models (SPEC §5): one entry function per name, all built by ``_build``.

Defaults follow the paper: S-LSTM and CSP on the grid neighbourhood, the others on the distance
neighbourhood; maneuver recognition on for Polar-Vr only (the paper's setup, Table II) and switchable
for every model with ``maneuvers=True/False``.
"""

from __future__ import annotations

from typing import Any

from trajpool.models.backbone import TrajectoryModel
from trajpool.models.baselines import DEFAULT_METHOD, ROBUST_METHODS, ConstantVelocity
from trajpool.models.protocol import TrajectoryPredictor
from trajpool.models.registry import MODELS

COMMON = {"neighbourhood": "distance", "maneuvers": False, "angle_encoding": "raw", "embed_dim": 32,
          "enc_dim": 64, "dyn_dim": 32, "dec_dim": 128, "output_scale": None,
          "anchor": "none", "lane_context": False, "context_dim": 16, "maneuver_hidden": 0,
          "ego_input": "native", "output_space": "native"}


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def _build(name: str, pooling: str, representation: str, pooling_defaults: dict[str, Any],
           kwargs: dict[str, Any], **defaults: Any) -> TrajectoryModel:
    allowed = {**COMMON, "representation": representation, **defaults, **pooling_defaults}
    unknown = sorted(set(kwargs) - set(allowed))
    if unknown:
        raise ValueError(f"unknown argument(s) {', '.join(unknown)} for model {name!r}; "
                         f"valid: {', '.join(sorted(allowed))}")
    args = {**allowed, **kwargs}
    pooling_args = {k: args.pop(k) for k in pooling_defaults}
    model = TrajectoryModel(name=name, pooling=pooling, pooling_args=pooling_args, **args)
    model.config = {k: _plain(v) for k, v in {**args, **pooling_args}.items()}
    return model


@MODELS.register("slstm")
def slstm(**kwargs: Any) -> TrajectoryPredictor:
    """S-LSTM social pooling: FC per cell (``cell_fc``) + SUM pooling (4, 3) on the 13 × 3 grid."""
    return _build("slstm", "slstm", "cartesian", {"cell_fc": True}, kwargs, neighbourhood="grid")


@MODELS.register("csp")
def csp(**kwargs: Any) -> TrajectoryPredictor:
    """Convolutional social pooling (CS-LSTM)."""
    return _build("csp", "csp", "cartesian", {"conv_dim": 64, "out_channels": 16}, kwargs, neighbourhood="grid")


_MLP = {"pos_embed_dim": 64, "mlp_dim": 256}


@MODELS.register("sgan")
def sgan(**kwargs: Any) -> TrajectoryPredictor:
    """S-GAN pooling on Cartesian (Δx, Δy)."""
    return _build("sgan", "sgan", "cartesian", dict(_MLP), kwargs)


@MODELS.register("polar")
def polar(**kwargs: Any) -> TrajectoryPredictor:
    """The same max pooling on (r, φ) histories and relative positions; output (r, φ)."""
    return _build("polar", "sgan", "polar", dict(_MLP), kwargs)


@MODELS.register("polar_vr")
def polar_vr(**kwargs: Any) -> TrajectoryPredictor:
    """(r, φ, Vr) everywhere, trivariate output, maneuver recognition on by default."""
    return _build("polar_vr", "sgan", "polar_vr", dict(_MLP), kwargs, maneuvers=True)


@MODELS.register("vlstm")
def vlstm(**kwargs: Any) -> TrajectoryPredictor:
    """No pooling (V-LSTM): the ego's own history only."""
    return _build("vlstm", "none", "cartesian", {}, kwargs)


def _kinematic(name: str, kwargs: dict[str, Any], **fixed: Any) -> ConstantVelocity:
    """A constant-velocity baseline with the arguments ``kwargs`` (checked) over its defaults."""
    allowed = {"neighbourhood": "distance", "sigma0": (0.1, 0.2), "sigma_rate": (0.25, 1.0),
               **({} if "method" in fixed else {"method": DEFAULT_METHOD})}
    unknown = sorted(set(kwargs) - set(allowed))
    if unknown:
        raise ValueError(f"unknown argument(s) {', '.join(unknown)} for model {name!r}; "
                         f"valid: {', '.join(sorted(allowed))}")
    args = {**allowed, **kwargs}
    if "method" in args and args["method"] not in ROBUST_METHODS:
        raise ValueError(f"unknown method {args['method']!r} for model {name!r}; valid: {', '.join(ROBUST_METHODS)}"
                         " (the two-point rule is the model 'cv_raw')")
    model = ConstantVelocity(name=name, **args, **fixed)
    model.config = {k: _plain(v) for k, v in args.items()}
    return model


@MODELS.register("cv")
def cv(**kwargs: Any) -> TrajectoryPredictor:
    """Constant velocity filtered against position noise (``method`` "kalman" or "lsq"), no parameters."""
    return _kinematic("cv", kwargs)


@MODELS.register("cv_raw")
def cv_raw(**kwargs: Any) -> TrajectoryPredictor:
    """Constant velocity of the last two raw history points (0.2 s apart): what ``cv`` was before it
    filtered the velocity, kept to show what position noise does to it."""
    return _kinematic("cv_raw", kwargs, method="two_point")
