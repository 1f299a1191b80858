"""The ``trajpool`` command: one sub-command per stage function, no logic of its own.

Each sub-command lives in ``trajpool/commands/<name>.py`` with ``configure(parser)`` and
``run(args) -> int``; only the chosen one is imported, so ``trajpool inspect`` never pays for torch.
A command whose ``configure`` calls ``accept_overrides(parser)`` takes ``key=value`` config overrides
anywhere among its flags (``split_overrides`` says which tokens are overrides). What ``trajpool
--help`` says to users is ``DESCRIPTION`` and ``STAGES``; every option's help shows its default
(``HelpFormatter``) and every number is checked against its range while parsing (``number``).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import re
import sys
import textwrap
from collections.abc import Callable, Mapping, Sequence
from typing import Any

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
    "predict": "predict trajectories of vehicles in a track file, or follow a growing one frame by frame",
    "export": "export a trained model to TorchScript or ONNX",
    "plot": "draw one scene: a vehicle's history and future, its neighbours, and a run's predicted modes",
    "demo": "from nothing to results: simulate, prepare, train, evaluate, report",
}

# the commands as ``trajpool --help`` lists them: by pipeline stage, in the order a user meets them
STAGES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("data", ("simulate", "realism", "prepare", "inspect", "map", "export-mat")),
    ("training", ("models", "train")),
    ("results", ("evaluate", "benchmark", "report", "plot")),
    ("use", ("predict", "export")),
    ("all at once", ("demo",)),
)

DESCRIPTION = ("trajpool predicts where the vehicles around an automated car on a highway drive in the next "
               "5 s: LSTM encoder-decoders with maneuver-aware pooling (Hasan et al.), trained on NGSIM, highD, "
               "Deo-format .mat files or simulated scenes; tables per maneuver class with intervals, an HTML "
               "report, and models exported for deployment.")
EPILOG = ("Run 'trajpool COMMAND --help' for a command's flags; any configuration field can also be given as "
          "key=value (prepare, train, benchmark). Documentation: README.md and docs/cli.md (every flag, the "
          "key=value grammar, exit codes) in the trajpool repository.")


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


def command_list(width: int = 78) -> str:
    """The commands grouped by pipeline stage, one line each with its summary (``STAGES``)."""
    name_w = max(len(c) for c in COMMANDS) + 2
    lines = ["commands, by pipeline stage:"]
    for stage, names in STAGES:
        lines.append(f"  {stage}:")
        for name in names:
            wrapped = textwrap.wrap(COMMANDS[name], width - name_w - 4) or [""]
            lines.append(f"    {name:<{name_w}}{wrapped[0]}")
            lines.extend(" " * (name_w + 4) + more for more in wrapped[1:])
    return "\n".join(lines)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Every option's help ends with ``(default: …)`` unless it already names its default, or has
    none worth printing: a flag (off unless given), ``None`` (the help says what happens) or an empty list."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if "default" in text.lower() or action.nargs == 0 or action.default in (None, [], ()):
            return text
        return super()._get_help_string(action)


class MainHelpFormatter(argparse.RawDescriptionHelpFormatter, HelpFormatter):
    """``trajpool --help``: the description and the grouped command list as written (``command_list``)."""


def number(kind: Callable[[str], Any], low: float, *, strict: bool = False) -> Callable[[str], Any]:
    """An argparse ``type``: a number of ``kind`` (int or float) ≥ ``low`` (> with ``strict``). Anything
    else is a usage error that names the flag (argparse adds it), the value and what is valid:
    ``argument --epochs: must be an integer ≥ 1, got 0``."""
    what = "an integer" if kind is int else "a number"
    valid = f"{what} {'>' if strict else '≥'} {low:g}"

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {valid}, got {text!r}") from None
        if not (value > low if strict else value >= low):  # NaN fails too
            raise argparse.ArgumentTypeError(f"must be {valid}, got {text}")
        return value

    parse.__name__ = f"{kind.__name__} {'>' if strict else '≥'} {low:g}"  # argparse's name for the type
    return parse


positive_int = number(int, 1)  # counts that must be at least one: epochs, steps, strides, batches, threads
non_negative_int = number(int, 0)  # seeds (numpy refuses negative ones) and counts that may be 0 (bootstrap)
positive_float = number(float, 0, strict=True)  # minutes, scales
non_negative_float = number(float, 0)  # durations that may be 0


def add_dataset_argument(parser: argparse.ArgumentParser, help_text: str) -> None:
    """``--data DATASET`` as every command spells it, and the positional DATASET of older command lines
    as its alias (``dataset_argument`` reads the one given)."""
    parser.add_argument("dataset", nargs="?", metavar="DATASET", help="the same as --data (kept for older "
                                                                      "command lines)")
    parser.add_argument("--data", metavar="DATASET", help=f"{help_text} (required: --data or the positional "
                                                          "DATASET)")


def dataset_argument(args: argparse.Namespace) -> str:
    """The dataset of ``add_dataset_argument``: ``--data`` or the positional, not two different ones."""
    given = [p for p in (args.data, args.dataset) if p is not None]
    if not given:
        raise TrajpoolError("give the dataset: --data DATASET")
    if len(set(given)) > 1:
        raise TrajpoolError(f"two datasets given: --data {args.data} and {args.dataset}; give one")
    return given[0]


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
    parser = argparse.ArgumentParser(prog="trajpool", usage="%(prog)s [-h] [--version] [-v | -q] COMMAND [ARGS ...]",
                                     description=f"{textwrap.fill(DESCRIPTION, 78)}\n\n{command_list()}",
                                     epilog=textwrap.fill(EPILOG, 78), formatter_class=MainHelpFormatter)
    parser.add_argument("--version", action="version", version=f"trajpool {__version__}")
    add_log_flags(parser)
    # the same flags after the sub-command's name (a CommandParser as the sub-parsers are; only its actions are copied)
    common = CommandParser(add_help=False)
    add_log_flags(common, default=argparse.SUPPRESS)
    # listed by stage in the description (command_list), not once more under "positional arguments"
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=CommandParser, prog="trajpool",
                                help=argparse.SUPPRESS)
    for name, help_text in COMMANDS.items():
        p = sub.add_parser(name, description=help_text, parents=[common], formatter_class=HelpFormatter)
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
