"""Evaluation: metrics (pure functions), a deterministic pass over a split, per-sample errors and their
vehicle bootstrap, several training seeds in one result, the paper's tables, and maneuver recognition
metrics that hold under class imbalance."""

from trajpool.evaluate.bootstrap import combine_seeds, paired_difference_ci, rmse_ci, rmse_cis
from trajpool.evaluate.evaluate import evaluate_model
from trajpool.evaluate.maneuvers import maneuver_metrics
from trajpool.evaluate.samples import SampleErrors, stratified_indices

__all__ = ["SampleErrors", "combine_seeds", "evaluate_model", "maneuver_metrics", "paired_difference_ci", "rmse_ci",
           "rmse_cis", "stratified_indices"]
