"""The benchmark stage: train (or reuse) every variant of a recipe (``trajpool.recipes``: the paper's
variants plus vlstm and cv) on one dataset with the same budget, once per training seed; evaluate each
on the test split (every lane-change sample, keep samples thinned by ``eval_stride`` and reweighted);
write the paper's Tables I–III with bootstrap intervals, seed spread and significance-tested winners.

One job per module: ``spec`` (``BenchmarkSpec``, each variant's config from its recipe), ``layout``
(the folder's paths), ``run`` (train or reuse, evaluate or reuse, ``run_benchmark``), ``stats`` (the
ratio to CV, the paired comparisons) and ``render`` (every table and README of the folder).

Layout of ``out``::

    runs/<variant>/                  one ``trajpool train`` run folder (a single ``--seed``), or
    runs/<variant>/seed<k>/          one per training seed (``--seeds``)
    results/<variant>.json           the ``trajpool evaluate --json`` object; with several seeds the
                                     mean over seeds, ``rmse_std`` and ``seeds`` (``combine_seeds``)
    results/<variant>.errors.npz     per-sample squared errors (the paired bootstrap of the tables)
    results/per_seed/<variant>/seed<k>.json, .errors.npz   the same per seed (several seeds)
    table1..3.{md,csv,json,tex}, ratio_to_cv.{json,md}, tables.md, README.md, benchmark.json, commands.txt
    cross/<name>/                    the same results/ and tables for each ``test_data`` dataset
                                     (evaluated, never trained on: the cross-scene columns)
    results/<variant>_ens<N>.json, .errors.npz   with ``ensemble`` and N ≥ 2 seeds: the seeds' runs as
                                     one deep ensemble (``models.ensemble``), in ratio_to_cv and the
                                     paired comparisons (not in the paper's Tables I–III)

Reuse: a finished run with the same budget and the same code and dataset versions
(``trajpool.versions``) is reused, an interrupted one resumed; a run with another budget is refused,
and a run made by other versions is refused with the command that removes it (``on_stale="refuse"``,
the CLI) or retrained (``on_stale="rebuild"``, the demo, which owns its folders). An evaluation is
reused only for the same checkpoint, data, test stride, bootstrap settings and versions.
"""

from trajpool.benchmark.layout import ensemble_name, result_paths, results_folders, run_dir, variant_errors
from trajpool.benchmark.render import Tabulated, tabulate
from trajpool.benchmark.run import evaluate_or_reuse, evaluate_variant, run_benchmark, train_or_reuse
from trajpool.benchmark.spec import BenchmarkSpec, scoped_overrides, variant_config
from trajpool.benchmark.stats import pairwise, ratio_to_cv

__all__ = ["BenchmarkSpec", "Tabulated", "ensemble_name", "evaluate_or_reuse", "evaluate_variant", "pairwise",
           "ratio_to_cv", "result_paths", "results_folders", "run_benchmark", "run_dir", "scoped_overrides",
           "tabulate", "train_or_reuse", "variant_config", "variant_errors"]
