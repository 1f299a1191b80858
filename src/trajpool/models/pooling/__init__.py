"""Pooling modules (docs/reference.md §5), one file each, registered by name (one line per pooling)."""

from trajpool.models.pooling.base import POOLINGS, Pooling, PoolingInput, pooling_options
from trajpool.models.pooling.csp import ConvSocialPooling
from trajpool.models.pooling.none import NoPooling
from trajpool.models.pooling.sgan import MaxPooling
from trajpool.models.pooling.slstm import SocialPooling

POOLINGS.register("slstm", SocialPooling)
POOLINGS.register("csp", ConvSocialPooling)
POOLINGS.register("sgan", MaxPooling)
POOLINGS.register("none", NoPooling)

__all__ = ["POOLINGS", "Pooling", "PoolingInput", "pooling_options", "SocialPooling", "ConvSocialPooling",
           "MaxPooling", "NoPooling"]
