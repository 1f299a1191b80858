"""Evaluation when the report is made: a run folder that holds no physics baseline's evaluation (a
single ``trajpool train`` run, evaluated or not) is evaluated here, with the four physics baselines, on
the test split of its dataset (``--data`` or the one its config names), so that its report says what a
benchmark's does: RMSE per class with intervals, the ratio to the strongest baseline and the paired
comparisons (``benchmark.stats``, the benchmark's own statistics). Evaluation is deterministic, so a
run evaluated before with the same split and stride gets the same numbers again. The results are
written beside the report (``evaluations/<variant>.json``), as a record of what it shows.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from trajpool.benchmark.stats import pairwise, ratio_to_baseline
from trajpool.commands.evaluate import training_warnings
from trajpool.data.dataset import open_dataset, require_current
from trajpool.evaluate.evaluate import evaluate_model
from trajpool.evaluate.samples import SampleErrors
from trajpool.evaluate.tables import PHYSICS
from trajpool.io import write_json_atomic
from trajpool.models import create_model
from trajpool.report.naming import NOMANEUVER
from trajpool.train.run import open_run

log = logging.getLogger(__name__)

DEFAULT_STRIDE = 50  # keep samples every 50th frame, reweighted in "overall": the built-in benchmark's
BOOTSTRAP = 1000
CI_SEED = 0


@dataclass
class Evaluated:
    """What was evaluated here: {variant: result}, the ratio to the strongest baseline, the pairs and
    {checkpoint: variant} of the runs."""

    results: dict[str, dict[str, Any]] = field(default_factory=dict)
    ratio: dict[str, Any] = field(default_factory=dict)
    pairs: list[dict[str, Any]] = field(default_factory=list)
    variants: dict[Path, str] = field(default_factory=dict)
    stride: int = DEFAULT_STRIDE
    data: Path | None = None


def variant_name(result: dict[str, Any]) -> str:
    """The recipe's name of the variant an evaluation is of: its model, ``_nomaneuver`` without maneuver
    recognition (a physics baseline is its model)."""
    model = str(result.get("model"))
    return model if model in PHYSICS or result.get("maneuvers", True) else model + NOMANEUVER


def evaluate_here(checkpoints: Sequence[Path], data: Path, out_dir: Path, stride: int = DEFAULT_STRIDE,
                  bootstrap: int = BOOTSTRAP) -> Evaluated:
    """Each checkpoint's run and every physics baseline on the test split of ``data``; results
    written to ``out_dir/evaluations/``."""
    dataset = open_dataset(data)
    require_current(dataset)
    done = Evaluated(stride=stride, data=Path(data))
    errors: dict[str, list[SampleErrors]] = {}
    for ckpt in checkpoints:
        run = open_run(ckpt)
        res, err = evaluate_model(run.model, dataset, "test", "deo", stride=stride, feature_config=run.features,
                                  bootstrap=bootstrap, ci_seed=CI_SEED, return_errors=True)
        res.update(checkpoint=str(ckpt), data=str(data), training=run.training,
                   warnings=training_warnings(run.model, run.training))
        name = variant_name(res)
        done.results[name], errors[name], done.variants[ckpt] = res, [err], name
    for baseline in PHYSICS:
        res, err = evaluate_model(create_model(baseline), dataset, "test", "deo", stride=stride, bootstrap=bootstrap,
                                  ci_seed=CI_SEED, return_errors=True)
        res["data"] = str(data)
        done.results[baseline], errors[baseline] = res, [err]
    done.ratio = ratio_to_baseline(done.results)
    done.pairs = pairwise(done.results, errors, bootstrap, CI_SEED) if bootstrap > 0 else []
    for name, res in done.results.items():
        write_json_atomic(out_dir / "evaluations" / f"{name}.json", res)
    log.info("report: evaluated %s on %s (stride %d)", ", ".join(done.results), data, stride)
    return done
