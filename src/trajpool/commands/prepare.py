"""``trajpool prepare PATH... --out DATASET_DIR [--format F] [--location L [--allow-unknown-location]]
[--strict] [--config TOML] [key=value ...]``.

``--out`` may name an existing dataset folder: it is replaced atomically (the old one stays until the
new one is complete), so the command a stale dataset's error message prints rebuilds it in place. A
``--location`` with no known lane roles is refused (a typo would silently lose the merge class);
``add_location_arguments`` and ``checked_location`` give realism and map the same rule."""

from __future__ import annotations

import argparse
import dataclasses

from trajpool.cli import accept_overrides
from trajpool.config import load_config
from trajpool.errors import InputError, TrajpoolError


def configure(parser: argparse.ArgumentParser) -> None:
    # the data stage (numpy) once this command is chosen: inspect imports this module, its --help stays fast
    from trajpool.data.build import PrepareConfig

    keys = ", ".join(f"{f.name}={f.default}" for f in dataclasses.fields(PrepareConfig))
    parser.epilog = f"config keys (defaults): {keys}"
    parser.add_argument("items", nargs="+", metavar="PATH|key=value",
                        help="raw files or folders (NGSIM text/CSV, Deo .mat, highD), then PrepareConfig "
                             "overrides such as lat_label=deo split=random_vehicle d_lat=5.49")
    parser.add_argument("--out", required=True, metavar="DATASET_DIR", help="dataset folder to write")
    parser.add_argument("--format", dest="fmt", default=None, metavar="F",
                        help="force a reader (default: detected from the content)")
    add_location_arguments(parser, "us101 or i80: sets the lane roles (and so the merge class)")
    parser.add_argument("--config", default=None, metavar="TOML",
                        help="PrepareConfig values in a TOML file (default: none, the defaults below)")
    parser.add_argument("--strict", action="store_true",
                        help="refuse an input with an impossible value (negative speed, lane 0, …) or a conflicting "
                             "duplicate row, naming the file, vehicle, frame, column and valid range "
                             "(default: such rows are dropped and counted in the cleaning report)")
    accept_overrides(parser)  # items keeps the paths (an existing path is never an override)


def add_location_arguments(parser: argparse.ArgumentParser, help_text: str) -> None:
    """``--location L`` and ``--allow-unknown-location``, read by ``checked_location``."""
    parser.add_argument("--location", default=None, metavar="L",
                        help=f"{help_text} (default: from the file names, a JSON sidecar or the CSV's Location column)")
    parser.add_argument("--allow-unknown-location", action="store_true",
                        help="take a --location with no known lane roles as a plain name (its recordings get no "
                             "merge class) instead of refusing it")


def checked_location(args: argparse.Namespace) -> str | None:
    """``--location`` as given; one that names no known lane-role table is refused, listing the known ones,
    unless ``--allow-unknown-location``."""
    # the data stage (numpy) once this command is chosen: inspect imports this module, its --help stays fast
    from trajpool.data.tracks import LOCATION_LANE_ROLES, normalise_location

    location = args.location
    if location is None or args.allow_unknown_location or normalise_location(location) in LOCATION_LANE_ROLES:
        return location
    known = ", ".join(sorted(LOCATION_LANE_ROLES))
    raise TrajpoolError(f"--location {location}: no such location; known: {known} (their lane roles give the merge "
                        f"class); --allow-unknown-location takes {location!r} as a plain name with no lane roles")


def run(args: argparse.Namespace) -> int:
    # heavy imports when the command runs (trajpool --help stays fast)
    from trajpool.data.build import PrepareConfig
    from trajpool.data.dataset import open_dataset
    from trajpool.data.prepare import prepare

    location = checked_location(args)
    try:
        config = load_config(PrepareConfig, args.config, args.overrides)
    except (ValueError, FileNotFoundError) as exc:
        raise InputError(args.config or "(command line)", str(exc)) from None
    out = prepare(args.items, args.out, fmt=args.fmt, location=location, config=config,
                  strict=getattr(args, "strict", False))
    s = open_dataset(out).summary()
    smp, cls = s["samples"], s["classes"]
    print(f"{out}: {s['recordings']} recording(s), {s['vehicles']:,} tracks, {s['rows']:,} rows, "
          f"{sum(smp.values()):,} samples (train {smp['train']:,} / val {smp['val']:,} / test {smp['test']:,})")
    print(f"classes: keep {cls['keep']:,}, merge {cls['merge']:,}, left {cls['left']:,}, right {cls['right']:,}; "
          f"lane changes: {s['lane_changes']['left']:,} left, {s['lane_changes']['right']:,} right"
          + ("; split is LEAKY (random samples)" if s["leaky"] else ""))
    print(f"longitudinal labels: {describe_lon_rule(s['lon_rule'])}")
    print(f"speeds: {describe_speed_source(s['speed_source'])}")
    return 0


def describe_speed_source(source: dict) -> str:
    """One line: where the speeds came from, per recording where any was replaced by the positions'."""
    recs = source.get("recordings") or []
    replaced = [r for r in recs if r["source"] == "positions"]
    line = {"recorded": "the recorded column", "positions": "fitted to the positions (data/speeds.py)",
            "mixed": "mixed"}.get(str(source.get("used")), str(source.get("used")))
    if source.get("requested"):
        line += f" (speed_source={source['requested']})"
    if replaced and source.get("requested") == "auto":
        line += "; replaced where the recorded speed jitters like differenced noise: " + ", ".join(
            f"{r['name']} ({r['jitter']:.2f} m/s)" for r in replaced)  # auto replaces a finite jitter only
    return line


def describe_lon_rule(rule: dict) -> str:
    """One line: the rule used overall (and as configured), and per recording when they differ."""
    line = f"{rule.get('used')} rule"
    if rule.get("requested"):
        line += f" (lon_rule={rule['requested']})"
    recs = rule.get("recordings") or []
    if len({r["rule"] for r in recs}) > 1:
        line += ": " + ", ".join(f"{r['name']} {r['rule']}" for r in recs)
    return line
