"""trajpool: maneuver-aware pooling for highway vehicle trajectory prediction.

Stages (each a sub-package, each usable from Python and from the ``trajpool`` command):
data → features → models → train → evaluate → report.
"""

__version__ = "0.1.0"
