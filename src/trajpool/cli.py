"""The ``trajpool`` command: one sub-command per stage function, no logic of its own.

Each sub-command lives in ``trajpool/commands/<name>.py`` with ``configure(parser)`` and
``run(args) -> int``; only the chosen one is imported, so ``trajpool inspect`` never pays for torch.
A command whose ``configure`` calls ``accept_overrides(parser)`` takes ``key=value`` config overrides
anywhere among its flags (``split_overrides`` says which tokens are overrides).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import re
import sys
from collections.abc import Mapping, Sequence

from trajpool import __version__
from trajpool.errors import TrajpoolError
from trajpool.progress import set_quiet

COMMANDS: dict[str, str] = {
    "simulate": "simulate highway scenes with Eclipse SUMO, written as NGSIM text files",
    "realism": "summarise a simulated (or real NGSIM) recording: speeds, lane changes, percentiles",
    "prepare": "turn raw files (NGSIM text/CSV, Deo .mat, highD) into an on-disk dataset",
    "inspect": "print the summary of a prepared dataset",
    "map": "show a lane map (of a dataset, a run or a file), write it, or make one from track files",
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


_NAME = r"[A-Za-z_][A-Za-z0-9_]*"
# key=value, key a dotted identifier, optionally after SCOPE: (comma-separated names: cartesian:frame=moving)
OVERRIDE = re.compile(rf"(?:{_NAME}(?:,{_NAME})*:)?{_NAME}(?:\.{_NAME})*=")


def is_override(token: str) -> bool:
    """``key=value`` with ``key`` a dotted identifier (``lr=5e-4``, ``model_args.anchor=cv``), optionally
    scoped by ``SCOPE:`` with comma-separated names (``cartesian:frame=moving``, ``csp,sgan:lr=1e-3``);
    the value is anything (``device=cuda:0``, ``a=b=c``). An existing file or folder is never an override."""
    return OVERRIDE.match(token) is not None and not os.path.exists(token)


def split_overrides(tokens: Sequence[str], option_values: Mapping[str, int] | None = None
                    ) -> tuple[list[str], list[str]]:
    """``(others, overrides)``: the ``is_override`` tokens, in order, and the rest, in order.

    ``option_values`` maps an option (``--out``) to the number of values it takes (0 for a flag, 0 for a
    list option such as ``nargs="+"``, whose values end at the first override): the values that follow
    such an option stay with it (``--out lr=1`` names a folder), as argparse reads them, also after an
    unambiguous abbreviation (``--ou``). ``--`` has no special meaning here: overrides after it are
    overrides."""
    option_values = option_values or {}
    others, overrides = [], []
    owed = 0  # values still owed to the option just read
    for token in tokens:
        if owed and not token.startswith("-"):
            others.append(token)
            owed -= 1
            continue
        if is_override(token):
            overrides.append(token)
            continue
        others.append(token)
        owed = _values_taken(token, option_values)
    return others, overrides


def _values_taken(token: str, option_values: Mapping[str, int]) -> int:
    """How many values the option ``token`` takes (0 when it is no option), as argparse matches it:
    exactly, or as the start of one long option only."""
    if token in option_values:
        return option_values[token]
    named = [o for o in option_values if token.startswith("--") and token != "--" and o.startswith(token)]
    return option_values[named[0]] if len(named) == 1 else 0


class CommandParser(argparse.ArgumentParser):
    """A sub-command's parser. After ``accept_overrides`` it takes ``key=value`` overrides anywhere
    (``split_overrides``, before argparse sees the tokens: a ``nargs="+"`` option cannot swallow them)
    into ``args.overrides``, after any tokens of a positional named ``overrides``; the other positionals
    may stand among the flags too (argparse's intermixed parsing). The options that take a value are
    those added with ``parser.add_argument`` (not through an argument group)."""

    def __init__(self, *args, **kwargs) -> None:
        self.option_values: dict[str, int] = {}  # option string -> values it takes (add_argument)
        self.accepts_overrides = False
        super().__init__(*args, **kwargs)

    def add_argument(self, *args, **kwargs):
        action = super().add_argument(*args, **kwargs)
        n = action.nargs
        self.option_values.update(dict.fromkeys(
            action.option_strings, 1 if n in (None, "?") else n if isinstance(n, int) else 0))
        return action

    def parse_known_args(self, args=None, namespace=None):
        if not self.accepts_overrides:  # also while parse_known_intermixed_args calls back here
            return super().parse_known_args(args, namespace)
        others, overrides = split_overrides(sys.argv[1:] if args is None else list(args), self.option_values)
        self.accepts_overrides = False
        try:
            ns, extras = self.parse_known_intermixed_args(others, namespace)
        finally:
            self.accepts_overrides = True
        ns.overrides = [*(getattr(ns, "overrides", None) or []), *overrides]
        return ns, extras


def accept_overrides(parser: argparse.ArgumentParser) -> None:
    """Let a sub-command (``parser`` as ``build_parser`` gives it to ``configure``) take ``key=value``
    overrides anywhere among its flags, into ``args.overrides`` (``CommandParser``)."""
    if not isinstance(parser, CommandParser):
        raise TypeError(f"accept_overrides needs the CommandParser that build_parser makes, not {type(parser)}")
    parser.accepts_overrides = True


def add_log_flags(parser: argparse.ArgumentParser, default: object = False) -> None:
    """``-v/--verbose`` (debug logging) and ``-q/--quiet`` (``trajpool.progress.set_quiet`` and WARNING
    logging: only results, warnings and errors), one or the other."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument("-v", "--verbose", action="store_true", default=default, help="debug logging")
    group.add_argument("-q", "--quiet", action="store_true", default=default,
                       help="no progress bars or progress/log lines: only results, warnings and errors")


def build_parser(command: str | None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="trajpool", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"trajpool {__version__}")
    add_log_flags(parser)
    # the same flags after the sub-command's name (a CommandParser as the sub-parsers are; only its actions are copied)
    common = CommandParser(add_help=False)
    add_log_flags(common, default=argparse.SUPPRESS)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=CommandParser)
    for name, help_text in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text, parents=[common])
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
    level = logging.WARNING if args.quiet else logging.DEBUG if args.verbose else logging.INFO
    logging.basicConfig(level=level, format="%(message)s", stream=sys.stderr)
    logging.getLogger().setLevel(level)  # also where logging was configured before (basicConfig did nothing)
    set_quiet(args.quiet)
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
