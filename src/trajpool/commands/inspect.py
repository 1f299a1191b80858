"""``trajpool inspect --data DATASET [--json]`` (or ``inspect DATASET``): the counts of a prepared dataset,
the data versions that made it (``"versions"``; stale ones are named) and the longitudinal label rule it used."""

from __future__ import annotations

import argparse
import json

from trajpool.cli import add_dataset_argument, dataset_argument
from trajpool.commands.prepare import describe_lon_rule
from trajpool.versions import DATA_VERSIONS, describe_stale


def configure(parser: argparse.ArgumentParser) -> None:
    add_dataset_argument(parser, "a folder written by `trajpool prepare`")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def format_table(s: dict) -> str:
    """The summary as aligned ``name  value`` lines, nested objects indented."""
    lines = []
    width = 24
    for key, value in s.items():
        if key == "lon_rule":
            lines.append(f"{key:<{width}} {describe_lon_rule(value)}")
        elif key == "events":  # split → class → vehicles
            lines.append(f"{key}: (vehicles with a lane change of each class)")
            for split, counts in value.items():
                shown = ", ".join(f"{c} {n:,}" for c, n in counts.items())
                lines.append(f"  {split:<{width - 2}} {shown}")
        elif isinstance(value, dict):
            lines.append(f"{key}:")
            for k, v in value.items():
                shown = f"{v:,.2f}" if isinstance(v, float) else f"{v:,}" if isinstance(v, int) else str(v)
                lines.append(f"  {k:<{width - 2}} {shown:>12}")
        else:
            shown = f"{value:,}" if isinstance(value, int) and not isinstance(value, bool) else str(value)
            lines.append(f"{key:<{width}} {shown:>12}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    # heavy imports when the command runs (trajpool --help stays fast)
    from trajpool.data.dataset import open_dataset

    path = dataset_argument(args)
    ds = open_dataset(path)
    summary = ds.summary()
    versions = ds.meta.get("versions")
    stale = ds.stale_versions()
    if args.json:
        print(json.dumps({**summary, "versions": versions, "stale_versions": stale}))
    else:
        print(f"dataset {path} (trajpool {ds.meta.get('trajpool_version')}, "
              f"lat_label={ds.config.lat_label}, split={ds.config.split})")
        print(format_table(summary))
        print(f"{'versions':<24} {describe_versions(versions)}")
        if stale:
            print(f"STALE: made by other data versions ({describe_stale(versions, DATA_VERSIONS)}); "
                  f"rebuild with: {ds.rebuild_command()}")
    return 0


def describe_versions(versions: object) -> str:
    """``format 1, cleaning 2, …`` or a note for a dataset made before versioning."""
    if not isinstance(versions, dict):
        return "none recorded (made before versioning)"
    return ", ".join(f"{k} {v}" for k, v in versions.items())
