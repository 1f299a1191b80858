"""Sample metrics beyond RMSE, NLL, ADE/FDE and minADE/minFDE (which live in ``evaluate/metrics.py``):
one file each, registered by name here (one line per metric), as poolings are (``base.py`` says what a
metric is). ``tests/test_sample_metrics.py`` checks every registered one: shape, NaN exactly where a
sample has no future, invariance to the order of the samples and to translating prediction and truth.
"""

from trajpool.evaluate.sample_metrics.base import SAMPLE_METRICS, SampleMetric
from trajpool.evaluate.sample_metrics.miss_rate import miss_rate, miss_rate_2m

SAMPLE_METRICS.register("miss_rate_2m", miss_rate_2m)

__all__ = ["SAMPLE_METRICS", "SampleMetric", "miss_rate", "miss_rate_2m"]
