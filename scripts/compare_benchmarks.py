"""One variant of two benchmark folders, paired on the same test samples: did an option help?

Every departure from the paper is chosen by measurement: train the benchmark twice, once with the
option (``trajpool benchmark … --out B key=value``) and once without (``--out A``), on the same data
and seeds, then

    .venv/bin/python scripts/compare_benchmarks.py A B [--variant polar_vr] [--variant-b NAME] \\
        [--bootstrap 1000] [--seconds 3,5] [--json OUT.json]

For the test split and every cross-scene set that both folders evaluated (``cross/<set>/``), and every
subset (overall, keep, merge, left, right), it prints the RMSE at 3 s and 5 s (`--seconds`) of each folder's variant
× CV (A's ``cv``; the mean over the training seeds ± their sd) and the paired difference B − A of the
seed-mean RMSE in metres with its 95 % vehicle-bootstrap interval (``paired_difference_ci``: both on
the same resamples of vehicles). An interval that holds 0 is a tie. ``A A --variant cv --variant-b
polar_vr`` pairs a variant with CV in one folder.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from trajpool.benchmark import results_folders, variant_errors
from trajpool.errors import TrajpoolError
from trajpool.evaluate.bootstrap import check_same_samples, paired_difference_ci, resampled_rmse
from trajpool.evaluate.samples import SUBSETS
from trajpool.io import write_json_atomic

SECONDS = (3, 5)  # the horizons reported by default (the paper's tables stop at 5 s)


def compare(a: Path, b: Path, variant: str, variant_b: str | None = None, n_boot: int = 1000,
            seed: int = 0, seconds: tuple[int, ...] = SECONDS) -> dict[str, Any]:
    """{set: {subset: {"vehicles", "samples", "a": {"rmse", "sd", "ratio"}, "b": {…}, "diff", "ci"}}} at
    ``seconds`` (a list per horizon), for the sets both folders evaluated; ratios to A's ``cv``. With
    ``a == b`` and ``variant="cv"`` it pairs ``variant_b`` with CV."""
    if not seconds or any(not 1 <= t <= 5 for t in seconds):
        raise ValueError(f"seconds must be within 1–5, got {list(seconds)}")
    variant_b = variant_b or variant
    sets_a, sets_b = results_folders(a), results_folders(b)
    common = [s for s in sets_a if s in sets_b]
    if not common:
        raise ValueError(f"{a} and {b} share no evaluated set")
    cols = np.asarray(seconds) - 1
    out: dict[str, Any] = {"seconds": list(seconds)}
    for name in common:
        ea, eb = variant_errors(sets_a[name], variant), variant_errors(sets_b[name], variant_b)
        cv = variant_errors(sets_a[name], "cv")
        try:
            check_same_samples(ea + eb + cv, f"{name}: the errors of {a} and {b}")
        except ValueError as exc:
            raise ValueError(f"{exc} (were both benchmarks run on the same data with the same "
                             "--eval-stride?)") from None
        rows: dict[str, Any] = {}
        for subset in SUBSETS:
            if not ea[0].rows(subset).any():
                continue
            point, _ = resampled_rmse(ea + eb + cv, subset, n_boot=0)  # (k, 5): every member's RMSE
            pa, pb, pcv = point[:len(ea)], point[len(ea):len(ea) + len(eb)], point[-1]
            ci = paired_difference_ci(eb, ea, subset, n_boot=n_boot, seed=seed)  # (5, 2): B − A
            rows[subset] = {"vehicles": ea[0].vehicles(subset), "samples": int(ea[0].rows(subset).sum()),
                            "a": _side(pa, pcv, cols), "b": _side(pb, pcv, cols),
                            "diff": (pb.mean(0) - pa.mean(0))[cols].tolist(),
                            "ci": ci[cols].tolist()}
        out[name] = rows
    return out


def _side(point: np.ndarray, cv: np.ndarray, cols: np.ndarray) -> dict[str, Any]:
    """One folder's seeds (k, 5) at ``cols``: the mean RMSE, the seeds' sd, the ratio to CV."""
    sd = point.std(0, ddof=1) if len(point) > 1 else np.full(point.shape[1], np.nan)
    return {"rmse": point.mean(0)[cols].tolist(), "sd": sd[cols].tolist(),
            "ratio": (point.mean(0) / cv)[cols].tolist(), "seeds": len(point)}


def _verdict(lo: float, hi: float) -> str:
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return "n/a"
    return "B better" if hi < 0 else "A better" if lo > 0 else "tie"


def markdown(table: dict[str, Any], a: str, b: str) -> str:
    secs = table["seconds"]
    at = " / ".join(f"{t} s" for t in secs)
    lines = [f"A = {a}, B = {b}; × CV at {at} (mean over seeds; ± the seeds' sd at {secs[-1]} s); B − A in m "
             "with its paired 95 % vehicle-bootstrap interval", ""]
    for name, rows in table.items():
        if name == "seconds":
            continue
        lines += [f"### {name}", "",
                  "| subset | vehicles | A × CV | B × CV | " + " | ".join(f"B − A at {t} s" for t in secs)
                  + f" | at {secs[-1]} s |", "|---|---|---|---|" + "---|" * len(secs) + "---|"]
        for subset, r in rows.items():
            def ratio(s: dict[str, Any]) -> str:
                sd = s["sd"][-1] / s["rmse"][-1] * s["ratio"][-1] if np.isfinite(s["sd"][-1]) else float("nan")
                return " / ".join(f"{v:.3f}" for v in s["ratio"]) + f" ± {sd:.3f}"
            diffs = [f"{d:+.2f} [{lo:+.2f}, {hi:+.2f}]" for d, (lo, hi) in zip(r["diff"], r["ci"])]
            lines.append(f"| {subset} | {r['vehicles']} | {ratio(r['a'])} | {ratio(r['b'])} | " + " | ".join(diffs)
                         + f" | {_verdict(*r['ci'][-1])} |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("a", type=Path, help="benchmark folder A (the baseline)")
    parser.add_argument("b", type=Path, help="benchmark folder B (with the option)")
    parser.add_argument("--variant", default="polar_vr", help="variant compared (default polar_vr)")
    parser.add_argument("--variant-b", default=None, help="B's variant, when it has another name")
    parser.add_argument("--bootstrap", type=int, default=1000, help="vehicle resamples (default 1000)")
    parser.add_argument("--ci-seed", type=int, default=0)
    parser.add_argument("--seconds", default="3,5", help="horizons in s, comma-separated (default 3,5)")
    parser.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = parser.parse_args(argv)
    try:
        seconds = tuple(int(t) for t in args.seconds.split(","))
        table = compare(args.a, args.b, args.variant, args.variant_b, args.bootstrap, args.ci_seed, seconds)
    except (TrajpoolError, FileNotFoundError, ValueError) as exc:
        parser.exit(2, f"compare_benchmarks: {exc}\n")
    print(markdown(table, str(args.a), str(args.b)))
    if args.json is not None:
        write_json_atomic(args.json, table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
