"""RMSE against optimizer steps, in distribution and on the cross-scene sets (issue 14 §2).

Sizes the demo's and the benchmark's training budget: each point is one benchmark run (the library
stage ``trajpool.benchmark.run_benchmark``) with the same schedule (``--epochs``, 1 MSE + 1 NLL epoch
by default) over a denser training sample stride, so a point with more steps also sees more distinct
samples, as a larger budget would. Every point is evaluated on the same test samples (the same
``--eval-stride``) of the training scenes and of every ``--test-data`` set.

    .venv/bin/python scripts/learning_curve.py --data out/benchmark/data-15minx4 \\
        --test-data out/benchmark/cross-us101-s21-d1.3-lc2013 out/benchmark/cross-i80-s22-d0.7-lc2013 \\
        --models polar_vr,csp --strides 200,100,50,25 --out out/curve --recipe trajpool

(``--recipe``: the variants' settings, ``configs/<recipe>/``; default the paper's; ``key=value`` overrides
apply after it, as in ``trajpool benchmark``.)

Writes ``OUT/stride<k>/`` (benchmark folders, reused when run again), ``OUT/curve.json`` (per model,
data set and stride: steps, samples seen, RMSE at 3 s and 5 s overall with its interval, ratio to CV)
and ``OUT/curve.png``.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from trajpool.benchmark import BenchmarkSpec, run_benchmark, run_dir
from trajpool.cli import CommandParser, accept_overrides
from trajpool.io import write_json_atomic
from trajpool.recipes import DEFAULT

log = logging.getLogger("learning_curve")


def point(spec: BenchmarkSpec, model: str, results: dict[str, Any]) -> dict[str, Any]:
    """One curve point of ``model`` on one data set (``results``: that set's {variant: evaluation})."""
    summary = json.loads((run_dir(spec, model, spec.seeds[0]) / "summary.json").read_text())
    ev, cv = results[model]["subsets"]["overall"], results["cv"]["subsets"]["overall"]
    return {"steps": summary["steps"], "samples_seen": summary.get("samples_seen"),
            "train_samples": summary.get("train_samples"), "n": ev["n"],
            "rmse_3s": ev["rmse"][2], "rmse_5s": ev["rmse"][4], "rmse_5s_ci": (ev.get("rmse_ci") or [None] * 5)[4],
            "ratio_3s": ev["rmse"][2] / cv["rmse"][2], "ratio_5s": ev["rmse"][4] / cv["rmse"][4]}


def curve_figure(curve: dict[str, dict[str, list[dict[str, Any]]]]):
    """RMSE at 5 s relative to CV against optimizer steps: one panel per data set, a line per model."""
    from matplotlib.ticker import NullFormatter

    from trajpool.report.figures import colour, new_figure

    sets = list(next(iter(curve.values())))
    fig = new_figure(4.2 * len(sets), 3.6)
    axes = fig.subplots(1, len(sets), squeeze=False)[0]
    for ax, name in zip(axes, sets):
        for j, (model, per_set) in enumerate(curve.items()):
            pts = sorted(per_set[name], key=lambda p: p["steps"])
            ax.plot([p["steps"] for p in pts], [p["ratio_5s"] for p in pts], "o-", label=model,
                    color=colour(j, len(curve)))
        ax.axhline(1.0, color="black", lw=0.8, ls="--")
        ax.set_xscale("log")
        steps = sorted({p["steps"] for per_set in curve.values() for p in per_set[name]})
        ax.set_xticks(steps, [str(s) for s in steps])
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("optimizer steps (batch 128)")
        ax.set_title(name, fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("RMSE at 5 s / CV")
    axes[0].legend(fontsize=8)
    return fig


def main(argv: list[str] | None = None) -> int:
    parser = CommandParser(description=__doc__.split("\n")[0])
    accept_overrides(parser)  # key=value anywhere, as ``trajpool benchmark`` takes them
    parser.add_argument("--data", required=True)
    parser.add_argument("--test-data", nargs="*", default=[])
    parser.add_argument("--recipe", default=DEFAULT)
    parser.add_argument("--models", default="polar_vr,csp")
    parser.add_argument("--strides", default="200,100,50,25")
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--eval-stride", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--bootstrap", type=int, default=200)
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    out = Path(args.out)
    models = tuple(m for m in args.models.split(",") if m)
    test_data = list(args.test_data)
    overrides = tuple(args.overrides)
    curve: dict[str, dict[str, list[dict[str, Any]]]] = {m: {} for m in models}
    for stride in (int(s) for s in args.strides.split(",")):
        folder = out / f"stride{stride}"
        spec = BenchmarkSpec(data=args.data, out=str(folder), recipe=args.recipe, variants=models + ("cv",),
                             seeds=(args.seed,),
                             epochs=args.epochs, stride=stride, eval_stride=args.eval_stride,
                             overrides=(f"val_stride={max(2 * stride, 100)}", *overrides),
                             test_data=tuple(test_data), bootstrap=args.bootstrap,
                             command="scripts/learning_curve.py " + " ".join(argv or []))
        bench = run_benchmark(spec)
        sets = {"in distribution": bench["results"]}
        sets.update({name: c["results"] for name, c in bench["cross"].items()})
        for model in models:
            for name, results in sets.items():
                curve[model].setdefault(name, []).append(point(spec, model, results))
        log.info("stride %d done", stride)
    write_json_atomic(out / "curve.json", {"models": list(models), "strides": args.strides, "recipe": args.recipe,
                                          "overrides": list(overrides), "curve": curve})
    from trajpool.report.figures import figure_png

    (out / "curve.png").write_bytes(figure_png(curve_figure(curve)))
    for model, per_set in curve.items():
        for name, pts in per_set.items():
            log.info("%s %s: %s", model, name, "  ".join(f"{p['steps']}:{p['ratio_5s']:.3f}" for p in pts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
