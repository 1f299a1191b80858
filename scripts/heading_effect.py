"""How much the causal heading moved Polar / Polar-Vr (the honest-comparisons issue, §1 and §7).

Until trajpool's heading version 2 the per-row heading (an input of Polar and Polar-Vr at r ≈ 0 and
of every Vr) was a *centred* difference of frames t−5 … t+5: 0.5 s of the future leaked into the
inputs. This script measures what that leak was worth on a prepared dataset and a finished benchmark:

1. a copy of the dataset whose ``tracks/heading.npy`` is recomputed with the old centred rule
   (every other array is a symbolic link: nothing is copied; its meta.json says so in ``heading_rule``);
2. each variant retrained on it with exactly the configuration of the benchmark's run for one seed;
3. both evaluated on the same test samples, and the paired vehicle-bootstrap interval of
   RMSE(causal) − RMSE(centred) per class and horizon.

    .venv/bin/python scripts/heading_effect.py --data out/benchmark/data-15minx4 \\
        --bench out/benchmark/bench-… --out out/heading-effect [--variants polar,polar_vr] [--seed 0]

Writes ``OUT/heading_effect.json`` and ``OUT/heading_effect.md``. A measurement tool only: the leaky
dataset it makes must never be used for anything else.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
from dataclasses import replace
from pathlib import Path

import numpy as np

from trajpool.data import labels as lab
from trajpool.data.heading import centred_heading
from trajpool.formatting import fmt

log = logging.getLogger("heading_effect")


def leaky_copy(data: Path, out: Path) -> Path:
    """The dataset with the centred heading, every other file linked."""
    from trajpool.data.dataset import open_dataset

    if (out / "meta.json").exists():
        return out
    ds = open_dataset(data)
    tr = ds.tracks
    idx = lab.track_index(np.asarray(tr["recording"]), np.asarray(tr["vehicle"]), np.asarray(tr["frame"]))
    heading = centred_heading(np.asarray(tr["x"]), np.asarray(tr["y"]), idx)  # the pre-version-2 rule
    causal = np.asarray(tr["heading"])
    diff = np.abs(np.angle(np.exp(1j * (heading.astype(np.float64) - causal))))
    tmp = out.with_name(out.name + ".tmp")
    for f in sorted(data.rglob("*")):
        if f.is_file() and f.name != "meta.json" and f.relative_to(data).as_posix() != "tracks/heading.npy":
            (tmp / f.relative_to(data)).parent.mkdir(parents=True, exist_ok=True)
            os.symlink(f.resolve(), tmp / f.relative_to(data))
    np.save(tmp / "tracks" / "heading.npy", heading)
    meta = dict(ds.meta)
    meta["heading_rule"] = "centred ±5 frames (LEAKY: the pre-version-2 rule, for scripts/heading_effect.py only)"
    meta["heading_difference_rad"] = {q: float(np.percentile(diff, p)) for q, p in
                                      (("median", 50), ("p99", 99), ("max", 100))}
    (tmp / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    tmp.rename(out)
    return out


def main() -> None:
    from trajpool.data.dataset import open_dataset
    from trajpool.evaluate.bootstrap import paired_difference_ci
    from trajpool.evaluate.evaluate import evaluate_model
    from trajpool.evaluate.samples import SampleErrors
    from trajpool.train import train
    from trajpool.train.config import TrainConfig
    from trajpool.train.run import open_run

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, type=Path)
    p.add_argument("--bench", required=True, type=Path, help="a finished benchmark folder trained on --data")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--variants", default="polar,polar_vr")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--bootstrap", type=int, default=1000)
    args = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    args.out.mkdir(parents=True, exist_ok=True)
    leaky = leaky_copy(args.data, args.out / "data-centred")
    ds = open_dataset(leaky)
    report = {"data": str(args.data), "bench": str(args.bench), "seed": args.seed,
              "heading_difference_rad": ds.meta["heading_difference_rad"], "variants": {}}
    for variant in [v.strip() for v in args.variants.split(",") if v.strip()]:
        causal_run = args.bench / "runs" / variant / f"seed{args.seed}"
        if not causal_run.exists():
            causal_run = args.bench / "runs" / variant
        per = args.bench / "results" / "per_seed" / variant / f"seed{args.seed}"
        causal_res = json.loads(per.with_suffix(".json").read_text()) if per.with_suffix(".json").exists() else \
            json.loads((args.bench / "results" / f"{variant}.json").read_text())
        causal_err = SampleErrors.load(per.with_suffix(".errors.npz") if per.with_suffix(".json").exists()
                                       else args.bench / "results" / f"{variant}.errors.npz")
        saved = open_run(causal_run).config  # exactly the benchmark run's configuration
        cfg = replace(TrainConfig.from_dict(saved), data=str(leaky), out=str(args.out / "runs" / variant))
        run = Path(cfg.out)
        if not (run / "summary.json").exists():
            train(cfg, resume=run if (run / "last.pt").exists() else None)
        centred = open_run(run)
        res, err = evaluate_model(centred.model, ds, "test", stride=causal_res["stride"], bootstrap=args.bootstrap,
                                  feature_config=centred.features, return_errors=True)
        entry = {}
        for subset in ("overall", "keep", "merge", "left", "right"):
            ci = paired_difference_ci(causal_err, err, subset, n_boot=args.bootstrap)
            entry[subset] = {"causal": causal_res["subsets"][subset]["rmse"], "centred": res["subsets"][subset]["rmse"],
                             "n": res["subsets"][subset]["n"],
                             "difference_ci": [[None if not np.isfinite(v) else float(v) for v in row] for row in ci]}
        report["variants"][variant] = entry
        log.info("%s: RMSE at 5 s causal %s, centred %s", variant, entry["overall"]["causal"][4],
                 entry["overall"]["centred"][4])
    (args.out / "heading_effect.json").write_text(json.dumps(report, indent=2) + "\n")
    lines = [f"Causal vs centred heading, seed {args.seed}, same test samples; difference = causal − centred "
             "(m), 95 % paired vehicle-bootstrap interval. Heading difference between the rules (rad): "
             + ", ".join(f"{k} {v:.3f}" for k, v in report["heading_difference_rad"].items()), "",
             "| variant | class | n | causal 1–5 s | centred 1–5 s | difference at 5 s [interval] |",
             "|---|---|---:|---|---|---|"]
    for variant, entry in report["variants"].items():
        for subset, e in entry.items():
            lo, hi = e["difference_ci"][4]
            d = None if e["causal"][4] is None or e["centred"][4] is None else e["causal"][4] - e["centred"][4]
            lines.append(f"| {variant} | {subset} | {e['n']} | {' '.join(fmt(v) for v in e['causal'])} | "
                         f"{' '.join(fmt(v) for v in e['centred'])} | {fmt(d)} [{fmt(lo)}, {fmt(hi)}] |")
    (args.out / "heading_effect.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
