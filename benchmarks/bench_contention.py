"""Two processes on one machine (issue 16 §4): training throughput alone and beside a second process.

    .venv/bin/python benchmarks/bench_contention.py --out benchmarks/results [--seconds 20] [--model csp]

Each worker trains ``--model`` on pre-built synthetic batches (batch 128, forward + NLL + backward +
Adam) for ``--seconds`` and reports its samples/s over the last two thirds of its run. Settings:

- ``alone``: one worker, torch's threads = the available CPUs (what trajpool used to do);
- ``pair-fixed``: two workers at once, each with that fixed thread count (a ``trajpool evaluate`` started
  beside a ``trajpool train``, before this issue);
- ``pair-share``: two workers at once, each with ``trajpool.runtime.CpuShare`` (what train and
  evaluate do now);
- ``alone-share``: one worker with ``CpuShare`` (it must keep the speed of ``alone``).

Writes ``bench_contention.json`` and ``bench_contention.md``. Run it with nothing else busy.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

WORKER = r"""
import json, sys, time
import torch
from trajpool.data.synthetic import random_batch
from trajpool.models import create_model
from trajpool.models.losses import maneuver_loss, nll_loss
from trajpool.runtime import CpuShare, available_cpus
name, seconds, share = sys.argv[1], float(sys.argv[2]), sys.argv[3] == "share"
gov = CpuShare(interval_s=1.0) if share else None
if gov is None:
    torch.set_num_threads(available_cpus())
torch.manual_seed(0)
model = create_model(name, maneuvers=True)
opt = torch.optim.Adam(model.parameters(), lr=1e-3)
batches = [random_batch(128, model.representation, model.neighbourhood, 12, seed=s) for s in range(3)]
t_start = time.perf_counter(); n = 0; t_count = None; threads = []
while time.perf_counter() - t_start < seconds:
    if t_count is None and time.perf_counter() - t_start > seconds / 3:
        t_count, n = time.perf_counter(), 0
    b = batches[n % 3]
    pred = model(b, modes="true")
    loss = nll_loss(pred, b) + maneuver_loss(pred, b)
    opt.zero_grad(set_to_none=True); loss.backward(); opt.step()
    n += 1
    if gov is not None:
        threads.append(gov.poll())
rate = 128 * n / (time.perf_counter() - t_count)
print(json.dumps({"samples_per_s": rate, "threads_final": torch.get_num_threads(),
                  "thread_changes": gov.changes if gov else 0}))
"""


def run_workers(model: str, seconds: float, modes: list[str]) -> list[dict]:
    procs = [subprocess.Popen([sys.executable, "-c", WORKER, model, str(seconds), mode], stdout=subprocess.PIPE,
                              text=True) for mode in modes]
    return [json.loads(p.communicate()[0].strip().splitlines()[-1]) for p in procs]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="benchmarks/results")
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--model", default="csp")
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args(argv)
    from run import machine, write_results  # benchmarks/run.py (this script's folder is on sys.path when run as a file)

    settings = {"alone": ["fixed"], "alone-share": ["share"], "pair-fixed": ["fixed", "fixed"],
                "pair-share": ["share", "share"]}
    results: dict[str, list[list[dict]]] = {name: [] for name in settings}
    for _ in range(args.repeats):
        for name, modes in settings.items():
            results[name].append(run_workers(args.model, args.seconds, modes))
            time.sleep(1.0)
    lines = [f"# Two processes on one machine ({args.model}, batch 128, {args.seconds:g} s per worker)", "",
             "| setting | worker samples/s | sum | threads at the end |", "|---|---|---:|---|"]
    for name, reps in results.items():
        for rep in reps:
            rates = [w["samples_per_s"] for w in rep]
            lines.append(f"| {name} | {' / '.join(f'{r:,.0f}' for r in rates)} | {sum(rates):,.0f} | "
                         f"{' / '.join(str(w['threads_final']) for w in rep)} |")
    report = {"machine": machine(), "model": args.model, "seconds": args.seconds, "results": results}
    write_results(args.out, "bench_contention", report, lines)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
