"""Models (docs/reference.md §5): the shared encoder–decoder, pooling registry, distributions, losses, checkpoints.

``create_model(name, **kwargs)`` builds any registered model (``MODELS.names()``):
slstm, csp, sgan, polar, polar_vr, vlstm, cv.
"""

from trajpool.models import zoo as _zoo  # noqa: F401  (registers the models)
from trajpool.models.prediction import Prediction
from trajpool.models.registry import MODELS, create_model

__all__ = ["MODELS", "create_model", "Prediction"]
