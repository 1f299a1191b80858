"""What a sample metric is, and the registry they are found in.

A sample metric maps one batch's prediction and truth to one number per sample: ``metric(pred,
batch) -> (B,)`` float tensor, NaN where it is undefined for a sample (e.g. a sample with no future
step). ``evaluate`` averages it per subset (over the samples where it is finite, keep-reweighted in
*overall* like every other number) and reports it as ``subsets.<subset>.metrics.<name>``.
"""

from __future__ import annotations

from typing import Callable

import torch

from trajpool.data.batch_types import Batch
from trajpool.models.prediction import Prediction
from trajpool.registry import Registry

SampleMetric = Callable[[Prediction, Batch], torch.Tensor]
SAMPLE_METRICS: Registry[SampleMetric] = Registry("sample metric")
