"""``trajpool benchmark``: train (or reuse) every paper variant plus vlstm and cv on one dataset with the
same seed and budget, evaluate them on the test split, write the paper's Tables I–III.

Layout of DIR: ``runs/<variant>/`` (each a ``trajpool train`` run folder), ``results/<variant>.json``
(the ``trajpool evaluate --json`` object), ``table1..3.{md,csv,json,tex}``, ``tables.md`` (all tables,
the per-model speed and the full metrics) and ``README.md`` (commands, versions, machine).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import shlex
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from trajpool.commands.train import allow_intermixed_overrides
from trajpool.errors import TrajpoolError

log = logging.getLogger(__name__)

# variant → (model, maneuver recognition). configs/<variant>.toml ship the same (checked by a test).
VARIANTS: dict[str, tuple[str, bool]] = {
    "slstm": ("slstm", True), "slstm_nomaneuver": ("slstm", False),
    "csp": ("csp", True), "csp_nomaneuver": ("csp", False),
    "sgan": ("sgan", True), "sgan_nomaneuver": ("sgan", False),
    "polar": ("polar", True), "polar_nomaneuver": ("polar", False),
    "polar_vr": ("polar_vr", True), "polar_vr_nomaneuver": ("polar_vr", False),
    "vlstm": ("vlstm", True),
    "cv": ("cv", False),
}
BUDGET_KEYS = ("data", "model", "maneuvers", "seed", "stride", "mse_epochs", "nll_epochs", "max_steps",
               "batch_size", "lr", "model_args")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="prepared dataset folder")
    parser.add_argument("--out", required=True, metavar="DIR", help="benchmark folder (runs are reused from it)")
    parser.add_argument("--epochs", type=int, metavar="N", help="epochs per model (split MSE:NLL 5:3; default 8)")
    parser.add_argument("--max-steps", type=int, metavar="N", help="optimizer steps per model at most")
    parser.add_argument("--stride", type=int, default=1, metavar="K", help="training sample stride")
    parser.add_argument("--eval-stride", type=int, default=1, metavar="K", help="test sample stride (default all)")
    parser.add_argument("--models", metavar="a,b,...", help=f"variants to run (default all: {','.join(VARIANTS)})")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int,
                        help="torch threads per model (default: as train, all cores on a CPU)")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="TrainConfig overrides for every model")
    allow_intermixed_overrides(parser)


def variant_config(variant: str, args: argparse.Namespace):
    from trajpool.train.config import load_train_config, split_epochs

    model, maneuvers = VARIANTS[variant]
    over = [f"data={args.data}", f"model={model}", f"maneuvers={str(maneuvers).lower()}",
            f"out={Path(args.out) / 'runs' / variant}", f"seed={args.seed}", f"stride={args.stride}",
            f"device={args.device}"] + list(args.overrides)
    if args.max_steps is not None:
        over.append(f"max_steps={args.max_steps}")
    if args.threads is not None:
        over.append(f"threads={args.threads}")
    if args.epochs is not None:
        mse, nll = split_epochs(args.epochs)
        over += [f"mse_epochs={mse}", f"nll_epochs={nll}"]
    try:
        return load_train_config(None, over)
    except ValueError as exc:
        raise TrajpoolError(str(exc)) from None


def train_or_reuse(variant: str, cfg) -> Path:
    """A finished run with the same budget is reused; an interrupted one resumed; a different one refused."""
    from trajpool.train import train

    run = Path(cfg.out)
    summary = run / "summary.json"
    if (run / "config.json").exists():
        saved = json.loads((run / "config.json").read_text())["train"]
        want = asdict(cfg)
        diff = [k for k in BUDGET_KEYS if saved.get(k) != want.get(k)]
        if diff:
            raise TrajpoolError(f"{run} was trained with a different {', '.join(diff)}; "
                                "use another --out or delete that run")
    if summary.exists() and json.loads(summary.read_text()).get("stop_reason") in ("epochs", "patience",
                                                                                     "max_steps"):
        log.info("%s: reusing the finished run %s", variant, run)
        return run
    if (run / "last.pt").exists():
        log.info("%s: resuming %s", variant, run)
        return train(cfg, resume=run)
    return train(cfg)


def _reusable_result(path: Path, ckpt: Path | None, args: argparse.Namespace) -> dict | None:
    """An earlier evaluation of the same checkpoint on the same data and test stride, else None."""
    if not path.exists():
        return None
    res = json.loads(path.read_text())
    if res.get("stride") != args.eval_stride or res.get("data") != str(args.data):
        return None
    if ckpt is not None and ckpt.stat().st_mtime > path.stat().st_mtime:
        return None
    return res


def versions() -> dict[str, Any]:
    import numpy
    import torch

    from trajpool import __version__

    return {"trajpool": __version__, "torch": torch.__version__, "numpy": numpy.__version__,
            "python": platform.python_version(), "machine": platform.machine(), "system": platform.platform(),
            "processor": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(),
            "torch_threads": torch.get_num_threads(),
            "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}


def _fmt(v: float | None, digits: int = 2) -> str:
    return "—" if v is None else f"{v:.{digits}f}"


def details_markdown(results: dict[str, dict], speed: dict[str, dict]) -> str:
    """Per-variant full metrics (overall) and training speed."""
    lines = ["| variant | n test | RMSE 1–5 s (m) | NLL 1–5 s (nats) | ADE | FDE | minADE | minFDE | "
             "lat acc | lon acc | train samples/s | epoch wall (s) | epochs | steps |",
             "|---|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for v, r in results.items():
        o = r["subsets"]["overall"]
        acc = r.get("maneuver_accuracy") or {}
        s = speed.get(v, {})
        lines.append(f"| {v} | {o['n']} | {' '.join(_fmt(x) for x in o['rmse'])} | "
                     f"{' '.join(_fmt(x) for x in o['nll'])} | {_fmt(o['ade'])} | {_fmt(o['fde'])} | "
                     f"{_fmt(o['min_ade'])} | {_fmt(o['min_fde'])} | {_fmt(acc.get('lat'))} | {_fmt(acc.get('lon'))} | "
                     f"{_fmt(s.get('train_samples_per_s'), 0)} | {_fmt(s.get('epoch_train_s'), 1)} | "
                     f"{s.get('epochs', '—')} | {s.get('steps', '—')} |")
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    import torch

    from trajpool.data.store import open_dataset
    from trajpool.evaluate.evaluate import evaluate_model, feature_config_for
    from trajpool.evaluate.tables import paper_tables, to_markdown, write_tables
    from trajpool.io import write_json_atomic, write_text_atomic
    from trajpool.models import create_model
    from trajpool.models.checkpoint import model_from_state
    from trajpool.train.checkpoint import find_checkpoint, load_checkpoint

    names = list(VARIANTS) if not args.models else [m.strip() for m in args.models.split(",") if m.strip()]
    unknown = [m for m in names if m not in VARIANTS]
    if unknown:
        raise TrajpoolError(f"unknown variant(s) {', '.join(unknown)}; valid: {', '.join(VARIANTS)}")
    out = Path(args.out)
    dataset = open_dataset(args.data)
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    results: dict[str, dict] = {}
    speed: dict[str, dict] = {}
    for variant in names:
        t0 = time.perf_counter()
        result_path = out / "results" / f"{variant}.json"
        if VARIANTS[variant][0] == "cv":
            model, stored, ckpt_path = create_model("cv"), None, None
        else:
            cfg = variant_config(variant, args)
            run_dir = train_or_reuse(variant, cfg)
            ckpt_path = find_checkpoint(run_dir)
            state = load_checkpoint(ckpt_path)
            model, stored = model_from_state(state["model"]), state.get("feature_config")
            speed[variant] = json.loads((run_dir / "summary.json").read_text())
        previous = _reusable_result(result_path, ckpt_path, args)
        if previous is not None:
            log.info("%s: reusing the evaluation %s", variant, result_path)
            results[variant] = previous
            continue
        t1 = time.perf_counter()
        # evaluation assembles its batches inline (no prefetch thread): every core for the model
        # (measured on 2 cores: 765 vs 569 samples/s with 2 vs 1 thread); --threads still wins
        torch.set_num_threads(args.threads or os.cpu_count() or 1)
        res = evaluate_model(model, dataset, "test", "deo", stride=args.eval_stride, device=args.device,
                             feature_config=feature_config_for(model, stored))
        res["variant"] = variant
        res["data"] = str(args.data)
        res["eval_s"] = time.perf_counter() - t1
        results[variant] = res
        write_json_atomic(result_path, res)
        log.info("%s: done in %.0f s (RMSE 1–5 s: %s m)", variant, time.perf_counter() - t0,
                 " ".join(_fmt(v) for v in res["subsets"]["overall"]["rmse"]))

    tables = paper_tables(results)
    write_tables(tables, out)
    command = "trajpool " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:] else "(python API)"
    history = out / "commands.txt"  # every call that trained or evaluated into DIR, in order
    with history.open("a") as f:
        f.write(f"{started}  {command}\n")
    ver = versions()
    meta = dataset.meta.get("counts", {})
    header = [f"# trajpool benchmark", "",
              f"Command: `{command}`  ", f"Started {started}, finished "
              f"{time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}.", "",
              f"Data: `{args.data}` ({dataset.num_samples} samples; counts {json.dumps(meta)[:400]})  ",
              f"Budget per model: epochs {args.epochs or 8} (MSE:NLL 5:3, at least one NLL epoch), max steps "
              f"{args.max_steps or '—'}, training stride {args.stride}, test stride {args.eval_stride}, seed "
              f"{args.seed}, torch threads {args.threads or 'default'}, overrides {' '.join(args.overrides) or '—'}.  ",
              "Commands run into this folder (runs and evaluations are reused across them):", "",
              *[f"    {line}" for line in history.read_text().splitlines()], "",
              "RMSE in metres at exactly 1–5 s (Deo convention), Cartesian, point = mean of the most probable "
              "maneuver mode; Tables II–III use the variants with maneuver recognition. Best of each row "
              "(per column group) in bold; — = no samples / not run.", "",
              "Versions: " + ", ".join(f"{k} {v}" for k, v in ver.items()), ""]
    body = [to_markdown(t) for t in tables]
    text = "\n".join(header) + "\n" + "\n".join(body) + "\n## All variants (overall test set)\n\n" + \
        details_markdown(results, speed)
    write_text_atomic(out / "tables.md", text)
    write_text_atomic(out / "README.md", text)
    write_json_atomic(out / "benchmark.json", {"command": command, "versions": ver, "data": str(args.data),
                                               "epochs": args.epochs, "max_steps": args.max_steps,
                                               "stride": args.stride, "eval_stride": args.eval_stride,
                                               "seed": args.seed, "speed": speed, "results": results})
    print(text, file=sys.stdout)
    return 0
