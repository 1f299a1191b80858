"""``trajpool models``: list the registered models with their default settings."""

from __future__ import annotations

import argparse
import json


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true",
                        help='print a JSON list of {"name", "parameters", "input", "output_dim"}')


def describe() -> list[dict[str, object]]:
    """One entry per registered model, built with its defaults."""
    # heavy imports when the command runs (trajpool --help stays fast)
    from trajpool.models import MODELS, create_model

    rows = []
    for name in MODELS.names():
        model = create_model(name)
        rows.append({"name": name,
                     "parameters": int(sum(p.numel() for p in model.parameters())),
                     "input": model.representation,
                     "output_dim": int(model.output_dim)})
    return rows


def run(args: argparse.Namespace) -> int:
    rows = describe()
    if args.json:
        print(json.dumps(rows))
        return 0
    print(f"{'name':<10} {'parameters':>10}  {'input':<10} {'output_dim':>10}")
    for r in rows:
        print(f"{r['name']:<10} {r['parameters']:>10,}  {r['input']:<10} {r['output_dim']:>10}")
    return 0
