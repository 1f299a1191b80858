"""``trajpool realism``: speeds over time, lane changes and merges per lane, lateral-speed and
acceleration percentiles of a recording (a simulated scene or a real NGSIM file, or a folder of them)."""

from __future__ import annotations

import argparse
import json

from trajpool.commands.prepare import add_location_arguments, checked_location


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", metavar="FILE_OR_DIR", help="a track file (NGSIM text, …) or a folder of them")
    parser.add_argument("--format", default=None, help="force a reader (default: detected from the content)")
    add_location_arguments(parser, "override the location (us101, i80)")
    parser.add_argument("--json", action="store_true", help="print a JSON list, one object per recording")


def run(args: argparse.Namespace) -> int:
    # heavy imports when the command runs (trajpool --help stays fast)
    from trajpool.data.readers import read_tracks
    from trajpool.sim.realism import format_summary, summarise

    table = read_tracks([args.path], fmt=args.format, location=checked_location(args))
    summaries = summarise(table)
    if args.json:
        print(json.dumps(summaries, indent=2))
    else:
        print("\n\n".join(format_summary(s) for s in summaries))
    return 0
