"""The registered models (docs/reference.md §5): one entry function per name, all built by ``_build``.

Defaults follow the paper: S-LSTM and CSP on the grid neighbourhood, the others on the distance
neighbourhood; maneuver recognition on for Polar-Vr only (the paper's setup, Table II) and switchable
for every model with ``maneuvers``. An entry function takes a ``ModelConfig`` and writes only the
model's own defaults; the sizes of a pooling default to its ``__init__`` signature.
"""

from __future__ import annotations

from dataclasses import asdict, replace

from trajpool.models.backbone import TrajectoryModel
from trajpool.models.baselines import Kinematic
from trajpool.models.config import POOLING_FIELDS, ModelConfig, Neighbourhood
from trajpool.models.pooling import pooling_options
from trajpool.models.protocol import TrajectoryPredictor
from trajpool.models.registry import MODELS


def _build(name: str, pooling: str, representation: str, config: ModelConfig, *,
           neighbourhood: Neighbourhood = "distance", maneuvers: bool = False) -> TrajectoryModel:
    """The model with ``config``, its None fields filled with the model's and the pooling's defaults."""
    own = pooling_options(pooling)
    foreign = [f for f in POOLING_FIELDS if f not in own and getattr(config, f) is not None]
    if foreign:
        raise ValueError(f"model {name!r} ({pooling} pooling) has no {', '.join(foreign)}; its pooling options: "
                         f"{', '.join(own) or 'none'}")
    defaults = {"neighbourhood": neighbourhood, "maneuvers": maneuvers, **own}
    config = replace(config, **{k: v for k, v in defaults.items() if getattr(config, k) is None})
    return TrajectoryModel(name, pooling, representation, config)


@MODELS.register("slstm")
def slstm(config: ModelConfig) -> TrajectoryPredictor:
    """S-LSTM social pooling: FC per cell (``cell_fc``) + SUM pooling (4, 3) on the 13 × 3 grid."""
    return _build("slstm", "slstm", "cartesian", config, neighbourhood="grid")


@MODELS.register("csp")
def csp(config: ModelConfig) -> TrajectoryPredictor:
    """Convolutional social pooling (CS-LSTM)."""
    return _build("csp", "csp", "cartesian", config, neighbourhood="grid")


@MODELS.register("sgan")
def sgan(config: ModelConfig) -> TrajectoryPredictor:
    """S-GAN pooling on Cartesian (Δx, Δy)."""
    return _build("sgan", "sgan", "cartesian", config)


@MODELS.register("polar")
def polar(config: ModelConfig) -> TrajectoryPredictor:
    """The same max pooling on (r, φ) histories and relative positions; output (r, φ)."""
    return _build("polar", "sgan", "polar", config)


@MODELS.register("polar_vr")
def polar_vr(config: ModelConfig) -> TrajectoryPredictor:
    """(r, φ, Vr) everywhere, trivariate output, maneuver recognition on by default."""
    return _build("polar_vr", "sgan", "polar_vr", config, maneuvers=True)


@MODELS.register("vlstm")
def vlstm(config: ModelConfig) -> TrajectoryPredictor:
    """No pooling (V-LSTM): the ego's own history only."""
    return _build("vlstm", "none", "cartesian", config)


def _kinematic(name: str, config: ModelConfig, motion: str) -> Kinematic:
    """A kinematic baseline: no architecture, so no ``model_args`` but the neighbourhood (and maneuvers off)."""
    given = [k for k, v in asdict(config).items()
             if k != "neighbourhood" and v != getattr(ModelConfig(), k) and not (k == "maneuvers" and v is False)]
    if given:
        raise ValueError(f"model {name!r} is a kinematic baseline with no architecture; it takes no "
                         f"{', '.join('model_args.' + k for k in given)}")
    neighbourhood: Neighbourhood = config.neighbourhood or "distance"
    model = Kinematic(name=name, neighbourhood=neighbourhood, motion=motion)
    model.config = replace(config, neighbourhood=neighbourhood, maneuvers=False)
    return model


@MODELS.register("cv")
def cv(config: ModelConfig) -> TrajectoryPredictor:
    """Constant velocity from a Kalman filter over the history, no parameters."""
    return _kinematic("cv", config, "kalman")


@MODELS.register("cv_raw")
def cv_raw(config: ModelConfig) -> TrajectoryPredictor:
    """Constant velocity of the last two raw history points (0.2 s apart): the stronger floor on
    noise-free tracks, where any filter's lag costs more than the noise it removes."""
    return _kinematic("cv_raw", config, "two_point")


@MODELS.register("cv_speed")
def cv_speed(config: ModelConfig) -> TrajectoryPredictor:
    """The recorded speed at t along the heading at t: exactly the extrapolation that the speed-anchored
    models of trajpool's recipe correct, so their gain over it is what the network adds."""
    return _kinematic("cv_speed", config, "speed")


@MODELS.register("ca")
def ca(config: ModelConfig) -> TrajectoryPredictor:
    """Constant acceleration from a Kalman filter over the history; along the road the speed stops at 0."""
    return _kinematic("ca", config, "ca")


PHYSICS_BASELINES = ("cv", "cv_raw", "cv_speed", "ca")  # every table names the strongest of them
