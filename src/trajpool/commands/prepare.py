"""``trajpool prepare PATH... --out DATASET_DIR [--format F] [--location L] [--strict] [--config TOML] [key=value ...]``.

``--out`` may name an existing dataset folder: it is replaced atomically (the old one stays until the
new one is complete), so the command a stale dataset's error message prints rebuilds it in place."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from trajpool.errors import InputError

_OVERRIDE = re.compile(r"^[A-Za-z_][A-Za-z0-9_.]*=")


class _IntermixedParser(argparse.ArgumentParser):
    """Lets ``key=value`` overrides follow the options (``PATH... --out DIR key=value``)."""

    _inside = False

    def parse_known_args(self, args=None, namespace=None):  # type: ignore[override]
        if self._inside:
            return super().parse_known_args(args, namespace)
        self._inside = True
        try:
            return self.parse_known_intermixed_args(args, namespace)
        finally:
            self._inside = False


def configure(parser: argparse.ArgumentParser) -> None:
    parser.__class__ = _IntermixedParser  # the sub-parser is created by cli.py; only its parsing changes
    import dataclasses

    from trajpool.data.store import PrepareConfig

    keys = ", ".join(f"{f.name}={f.default}" for f in dataclasses.fields(PrepareConfig))
    parser.epilog = f"config keys (defaults): {keys}"
    parser.add_argument("items", nargs="+", metavar="PATH|key=value",
                        help="raw files or folders (NGSIM text/CSV, Deo .mat, highD), then PrepareConfig "
                             "overrides such as lat_label=deo split=random_vehicle d_lat=5.49")
    parser.add_argument("--out", required=True, metavar="DATASET_DIR", help="dataset folder to write")
    parser.add_argument("--format", dest="fmt", default=None, metavar="F",
                        help="force a reader (default: detected from the content)")
    parser.add_argument("--location", default=None, metavar="L",
                        help="us101 or i80: sets the lane roles (and so the merge class)")
    parser.add_argument("--config", default=None, metavar="TOML", help="PrepareConfig values in a TOML file")
    parser.add_argument("--strict", action="store_true",
                        help="refuse an input with an impossible value (negative speed, lane 0, …) or a conflicting "
                             "duplicate row, naming the file, vehicle, frame, column and valid range "
                             "(default: such rows are dropped and counted in the cleaning report)")


def split_items(items: list[str]) -> tuple[list[str], list[str]]:
    """Paths and key=value overrides (an existing path that looks like an override stays a path)."""
    paths, overrides = [], []
    for item in items:
        if _OVERRIDE.match(item) and not Path(item).exists():
            overrides.append(item)
        else:
            paths.append(item)
    return paths, overrides


def run(args: argparse.Namespace) -> int:
    from trajpool.config import load_config
    from trajpool.data.store import PrepareConfig, open_dataset, prepare

    paths, overrides = split_items(args.items)
    if not paths:
        raise InputError("(command line)", "no input files given")
    try:
        config = load_config(PrepareConfig, args.config, overrides)
    except (ValueError, FileNotFoundError) as exc:
        raise InputError(args.config or "(command line)", str(exc)) from None
    out = prepare(paths, args.out, fmt=args.fmt, location=args.location, config=config,
                  strict=getattr(args, "strict", False))
    s = open_dataset(out).summary()
    smp, cls = s["samples"], s["classes"]
    print(f"{out}: {s['recordings']} recording(s), {s['vehicles']:,} tracks, {s['rows']:,} rows, "
          f"{sum(smp.values()):,} samples (train {smp['train']:,} / val {smp['val']:,} / test {smp['test']:,})")
    print(f"classes: keep {cls['keep']:,}, merge {cls['merge']:,}, left {cls['left']:,}, right {cls['right']:,}; "
          f"lane changes: {s['lane_changes']['left']:,} left, {s['lane_changes']['right']:,} right"
          + ("; split is LEAKY (random samples)" if s["leaky"] else ""))
    print(f"longitudinal labels: {describe_lon_rule(s['lon_rule'])}")
    return 0


def describe_lon_rule(rule: dict) -> str:
    """One line: the rule used overall (and as configured), and per recording when they differ."""
    line = f"{rule.get('used')} rule"
    if rule.get("requested"):
        line += f" (lon_rule={rule['requested']})"
    recs = rule.get("recordings") or []
    if len({r["rule"] for r in recs}) > 1:
        line += ": " + ", ".join(f"{r['name']} {r['rule']}" for r in recs)
    return line
