"""The ``trajpool`` command: one sub-command per stage function, no logic of its own.

Each sub-command lives in ``trajpool/commands/<name>.py`` with ``configure(parser)`` and
``run(args) -> int``; only the chosen one is imported, so ``trajpool inspect`` never pays for torch.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from trajpool import __version__
from trajpool.errors import TrajpoolError

COMMANDS: dict[str, str] = {
    "simulate": "simulate highway scenes with Eclipse SUMO, written as NGSIM text files",
    "realism": "summarise a simulated (or real NGSIM) recording: speeds, lane changes, percentiles",
    "prepare": "turn raw files (NGSIM text/CSV, Deo .mat, highD) into an on-disk dataset",
    "inspect": "print the summary of a prepared dataset",
    "export-mat": "write a prepared dataset as Deo-format TrainSet/ValSet/TestSet.mat",
    "models": "list the registered models",
    "train": "train a model on a prepared dataset",
    "evaluate": "evaluate a trained model (or the constant-velocity baseline)",
    "benchmark": "train and evaluate every paper variant and write the paper's tables",
    "report": "write the HTML report with figures for a run or benchmark folder",
    "predict": "predict trajectories of vehicles in a track file",
    "export": "export a trained model to TorchScript or ONNX",
    "demo": "from nothing to results: simulate, prepare, train, evaluate, report",
}


def build_parser(command: str | None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="trajpool", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"trajpool {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, help_text in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == command:
            module = importlib.import_module(f"trajpool.commands.{name.replace('-', '_')}")
            module.configure(p)
            p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command if command in COMMANDS else None)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(message)s", stream=sys.stderr)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 0 if args.command is None else 2
    try:
        return int(args._run(args) or 0)
    except TrajpoolError as exc:
        print(f"trajpool {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"trajpool {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
