"""Evaluation: metrics (pure functions), a deterministic pass over a split, per-sample errors and their
vehicle bootstrap, several training seeds in one result, the paper's tables."""

from trajpool.evaluate.bootstrap import combine_seeds, paired_difference_ci, rmse_ci, rmse_cis
from trajpool.evaluate.evaluate import evaluate_model
from trajpool.evaluate.samples import SampleErrors, stratified_indices

__all__ = ["SampleErrors", "combine_seeds", "evaluate_model", "paired_difference_ci", "rmse_ci", "rmse_cis",
           "stratified_indices"]
