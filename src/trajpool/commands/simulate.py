"""``trajpool simulate``: a highway scene simulated with Eclipse SUMO, written as an NGSIM text file.

Output: ``<out>/<scene>-sim-s<seed>.txt`` (the 18 NGSIM columns, feet, 10 Hz) and its sidecar
``<out>/<scene>-sim-s<seed>.json`` (scene, options, location, lane roles, SUMO version, counts), which
the NGSIM reader picks up for the location and lane roles.
"""

from __future__ import annotations

import argparse
import json

from trajpool.cli import non_negative_float, non_negative_int, positive_float
from trajpool.sim.scenes import SCENES


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scene", required=True, choices=SCENES.names(), help="us101 or i80")
    parser.add_argument("--minutes", type=positive_float, default=15.0, help="recorded minutes (default 15)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="seed of demand and SUMO (default 0)")
    parser.add_argument("--demand-scale", type=positive_float, default=1.0, metavar="F",
                        help="multiply the scene's flows by F (default 1)")
    parser.add_argument("--lc-model", default="sl2015", choices=("sl2015", "lc2013"),
                        help="sl2015: sub-lane model, realistic lateral motion (default); "
                             "lc2013: lane-centred, about 3x faster")
    parser.add_argument("--lc-duration", type=non_negative_float, default=None, metavar="S",
                        help="lc2013 only: seconds a lane change takes, a straight lateral ramp (default 3; "
                             "0: SUMO's instantaneous change, a one-step jump to the next lane)")
    parser.add_argument("--warmup", type=non_negative_float, default=None, metavar="S",
                        help="unrecorded warm-up in seconds (default: the scene's, 180 s)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--keep-work", metavar="DIR",
                        help="keep SUMO's network, routes and raw outputs here (default: removed)")
    parser.add_argument("--json", action="store_true", help="print the sidecar as JSON")


def run(args: argparse.Namespace) -> int:
    # heavy imports when the command runs (trajpool --help stays fast)
    from trajpool.sim.simulate import simulate

    result = simulate(args.scene, args.out, minutes=args.minutes, seed=args.seed, demand_scale=args.demand_scale,
                      lc_model=args.lc_model, warmup=args.warmup, keep_work=args.keep_work,
                      lc_duration=args.lc_duration)
    if args.json:
        print(json.dumps(result.meta, indent=2))
    else:
        c = result.meta["counts"]
        print(f"{result.path}  ({c['vehicles']} vehicles, {c['rows']} rows, lane changes "
              f"{c['lane_changes_left']} left / {c['lane_changes_right']} right, {c['merges']} merges; "
              f"{result.seconds:.1f} s)")
    return 0
