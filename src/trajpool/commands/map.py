"""``trajpool map``: show a lane map, write it to a file, or make one from track files (data/lanes.py).

    trajpool map --data DATASET [--out FILE.npz] [--plot FILE.png] [--json]   # the dataset's map
    trajpool map --run RUN_DIR …                                             # the map a run was trained with
    trajpool map --file FILE.npz …                                           # a map file
    trajpool map --tracks FILE [FILE …] [--location L] --out FILE.npz         # every row of the files

A map made from track files takes every one of their rows as support: give files that are never
evaluated (another day's recording of the road, a training split's files).
"""

from __future__ import annotations

import argparse
import json
import sys

from trajpool.commands.prepare import add_location_arguments, checked_location


def configure(parser: argparse.ArgumentParser) -> None:
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--data", metavar="DATASET", help="a dataset folder (trajpool prepare): its lane map")
    source.add_argument("--run", metavar="RUN_DIR", help="a run folder: the lane map it was trained with")
    source.add_argument("--file", metavar="FILE", help="a lane map file (.npz)")
    source.add_argument("--tracks", nargs="+", metavar="FILE", help="track files: a map of all their rows")
    add_location_arguments(parser, "with --tracks: the files' location (us101, i80)")
    parser.add_argument("--format", dest="fmt", default=None,
                        help="with --tracks: force the reader (default: detected from the content)")
    parser.add_argument("--out", default=None, metavar="FILE.npz", help="write the map here (default: not written)")
    parser.add_argument("--plot", default=None, metavar="FILE.png",
                        help="draw the lane centres (matplotlib; default: not drawn)")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def run(args: argparse.Namespace) -> int:
    # heavy imports when the command runs (trajpool --help stays fast)
    from pathlib import Path

    from trajpool.data.lanes import LaneMap, map_from_tables
    from trajpool.errors import TrajpoolError

    if args.data:
        from trajpool.data.dataset import open_dataset

        lane_map = open_dataset(args.data).lane_map
    elif args.run:
        from trajpool.train.run import open_run

        found = open_run(args.run).lane_map
        if found is None:
            raise TrajpoolError(f"{args.run}: the run folder holds no lane_map.npz (trained by older code)")
        lane_map = found
    elif args.file:
        lane_map = LaneMap.load(args.file)
    else:
        from trajpool.data.cleaning import clean
        from trajpool.data.readers import read_tracks

        table, _ = clean(read_tracks([Path(p) for p in args.tracks], fmt=args.fmt, location=checked_location(args)))
        lane_map = map_from_tables(table, f"every row of {', '.join(Path(p).name for p in args.tracks)}")
    if args.out:
        lane_map.save(args.out)
    if args.plot:
        from trajpool.report.figures import lane_map_figure

        lane_map_figure(lane_map, args.plot)
    summary = lane_map.summary()
    if args.json:
        print(json.dumps(summary))
    else:
        print(describe(summary))
    if args.out:
        print(f"wrote {args.out}", file=sys.stdout)
    return 0


def describe(summary: dict) -> str:
    """The map's summary as lines: per road its bins, the lanes present and their centres' range."""
    lines = [f"lane map {summary['digest']} ({summary['source'] or 'no source recorded'}): {summary['bin_m']:g} m "
             f"bins, a lane present with {summary['min_vehicles']} vehicles and {summary['min_rows']} rows"]
    for road, r in summary["roads"].items():
        span = "—" if r["y_m"] is None else f"y {r['y_m'][0]:.0f}…{r['y_m'][1]:.0f} m"
        lines.append(f"  {road}: {r['bins']} bins ({span}), {r['entries']} lane-bins present, "
                     f"{r['entries_below_support']} below the support")
        for lane, (lo, hi) in r["lanes"].items():
            lines.append(f"    lane {lane}: centre x {lo:.2f}…{hi:.2f} m")
    return "\n".join(lines)
