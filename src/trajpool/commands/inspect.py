"""``trajpool inspect DATASET [--json]``: the counts of a prepared dataset."""

from __future__ import annotations

import argparse
import json


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", metavar="DATASET", help="a folder written by `trajpool prepare`")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def format_table(s: dict) -> str:
    """The summary as aligned ``name  value`` lines, nested objects indented."""
    lines = []
    width = 24
    for key, value in s.items():
        if isinstance(value, dict):
            lines.append(f"{key}:")
            for k, v in value.items():
                shown = f"{v:,.2f}" if isinstance(v, float) else f"{v:,}" if isinstance(v, int) else str(v)
                lines.append(f"  {k:<{width - 2}} {shown:>12}")
        else:
            shown = f"{value:,}" if isinstance(value, int) and not isinstance(value, bool) else str(value)
            lines.append(f"{key:<{width}} {shown:>12}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from trajpool.data.store import open_dataset

    ds = open_dataset(args.dataset)
    summary = ds.summary()
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"dataset {args.dataset} (trajpool {ds.meta.get('trajpool_version')}, "
              f"lat_label={ds.config.lat_label}, split={ds.config.split})")
        print(format_table(summary))
    return 0
