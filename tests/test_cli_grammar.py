"""One command-line grammar: every option's help shows its default, every number is checked against its
range while parsing, ``--data`` names the dataset everywhere, ``export --to`` (``--format`` kept), an
unknown ``--location`` refused, and ``trajpool --help`` lists the commands by pipeline stage."""

from __future__ import annotations

import argparse
import logging
import re
from pathlib import Path

import pytest

from trajpool.cli import COMMANDS, STAGES, HelpFormatter, build_parser
from trajpool.cli import main as cli_main


def _command_parser(name: str) -> argparse.ArgumentParser:
    parser = build_parser(name)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


def _in_required_group(parser: argparse.ArgumentParser, action: argparse.Action) -> bool:
    return any(g.required and action in g._group_actions for g in parser._mutually_exclusive_groups)


ELSEWHERE: dict[str, str] = {}  # a command whose help is known not to show its defaults yet (none now)


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.xfail(reason=ELSEWHERE[n])) if n in ELSEWHERE
                                  else n for n in sorted(COMMANDS)])
def test_every_option_has_help_and_shows_its_default(name: str) -> None:
    """A flag's default is off; a required option (or one of a required group, or one whose help says it is
    required in another way) has none to show."""
    parser = _command_parser(name)
    formatter = HelpFormatter("trajpool")
    missing, no_default = [], []
    for action in parser._actions:
        if not action.option_strings or isinstance(action, (argparse._HelpAction, argparse._VersionAction)):
            continue
        flag = action.option_strings[-1]
        if not action.help:
            missing.append(flag)
        elif action.nargs != 0 and not action.required and not _in_required_group(parser, action) \
                and not re.search(r"\b(default|required)\b", formatter._get_help_string(action) or "", re.I):
            no_default.append(flag)
    assert not missing, f"trajpool {name}: options without help: {missing}"
    assert not no_default, f"trajpool {name}: options whose help shows no default: {no_default}"


def test_the_main_help_is_for_users_and_lists_the_commands_by_stage(capsys) -> None:
    staged = [c for _, names in STAGES for c in names]
    assert sorted(staged) == sorted(COMMANDS) and len(staged) == len(set(staged))  # each command once
    with pytest.raises(SystemExit) as exit_:
        cli_main(["--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith("usage: trajpool [-h] [--version] [-v | -q] COMMAND")
    assert "trajpool predicts where the vehicles" in text and "one sub-command per stage function" not in text
    assert "commands, by pipeline stage:" in text and "docs/cli.md" in text
    body = text.split("commands, by pipeline stage:")[1]
    assert body.index("  data:") < body.index("    prepare") < body.index("  training:") < body.index("    train ")
    assert cli_main([]) == 0  # no command: the help
    assert "usage: trajpool inspect" in _command_parser("inspect").format_usage()


@pytest.mark.parametrize("argv, flag, valid", [
    (["train", "--data", "D", "--out", "O", "--epochs", "0"], "--epochs", "an integer ≥ 1, got 0"),
    (["train", "--data", "D", "--out", "O", "--stride", "0"], "--stride", "an integer ≥ 1, got 0"),
    (["train", "--data", "D", "--out", "O", "--max-steps", "-2"], "--max-steps", "an integer ≥ 1, got -2"),
    (["train", "--data", "D", "--out", "O", "--seed", "-1"], "--seed", "an integer ≥ 0, got -1"),
    (["train", "--data", "D", "--out", "O", "--epochs", "two"], "--epochs", "an integer ≥ 1, got 'two'"),
    (["evaluate", "cv", "--data", "D", "--bootstrap", "-1"], "--bootstrap", "an integer ≥ 0, got -1"),
    (["evaluate", "cv", "--data", "D", "--batch-size", "0"], "--batch-size", "an integer ≥ 1, got 0"),
    (["evaluate", "cv", "--data", "D", "--stride", "0"], "--stride", "an integer ≥ 1, got 0"),
    (["evaluate", "cv", "--data", "D", "--ci-seed", "-3"], "--ci-seed", "an integer ≥ 0, got -3"),
    (["benchmark", "--data", "D", "--out", "B", "--threads", "0"], "--threads", "an integer ≥ 1, got 0"),
    (["benchmark", "--data", "D", "--out", "B", "--eval-stride", "0"], "--eval-stride", "an integer ≥ 1, got 0"),
    (["benchmark", "--data", "D", "--out", "B", "--epochs", "0"], "--epochs", "an integer ≥ 1, got 0"),
    (["benchmark", "--data", "D", "--out", "B", "--bootstrap", "-1"], "--bootstrap", "an integer ≥ 0, got -1"),
    (["simulate", "--scene", "us101", "--out", "S", "--minutes", "0"], "--minutes", "a number > 0, got 0"),
    (["simulate", "--scene", "us101", "--out", "S", "--minutes", "nan"], "--minutes", "a number > 0, got nan"),
    (["simulate", "--scene", "us101", "--out", "S", "--demand-scale", "-1"], "--demand-scale", "a number > 0"),
    (["simulate", "--scene", "us101", "--out", "S", "--warmup", "-5"], "--warmup", "a number ≥ 0, got -5"),
    (["simulate", "--scene", "us101", "--out", "S", "--seed", "-1"], "--seed", "an integer ≥ 0, got -1"),
    (["plot", "--data", "D", "--vehicle", "1", "--frame", "1", "--out", "p.png", "--modes", "0"], "--modes",
     "an integer ≥ 1, got 0"),
])
def test_numbers_out_of_range_are_usage_errors_naming_flag_value_and_range(argv, flag, valid, capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        cli_main(argv)
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert f"trajpool {argv[0]}: error: argument {flag}: must be {valid}" in err


def test_seeds_among_the_overrides_and_lists_are_checked_too(capsys) -> None:
    assert cli_main(["benchmark", "--data", "D", "--out", "B", "--seeds", "0,-1"]) == 2
    assert "--seeds: every seed must be ≥ 0, got 0,-1" in capsys.readouterr().err
    from trajpool.commands.train import build_config
    from trajpool.errors import TrajpoolError

    with pytest.raises(TrajpoolError, match="seed must be ≥ 0, got -4"):
        build_config(build_parser("train").parse_args(["train", "--data", "D", "--out", "O", "seed=-4"]))


def test_data_names_the_dataset_everywhere_the_positional_kept(small_dataset: Path, tmp_path: Path, capsys) -> None:
    assert cli_main(["inspect", "--data", str(small_dataset), "--json"]) == 0
    by_flag = capsys.readouterr().out
    assert cli_main(["inspect", str(small_dataset), "--json"]) == 0
    assert capsys.readouterr().out == by_flag
    assert cli_main(["inspect", "--json"]) == 2
    assert "give the dataset: --data DATASET" in capsys.readouterr().err
    assert cli_main(["inspect", str(small_dataset), "--data", str(tmp_path)]) == 2
    assert "two datasets given" in capsys.readouterr().err
    for k, argv in enumerate((["export-mat", "--data", str(small_dataset)], ["export-mat", str(small_dataset)])):
        out = tmp_path / f"mat{k}"
        assert cli_main([*argv, "--out", str(out), "--no-compress"]) == 0
        assert sorted(p.name for p in out.iterdir()) == ["TestSet.mat", "TrainSet.mat", "ValSet.mat"]
    for name in COMMANDS:  # every command that reads a prepared dataset takes --data
        options = {o for a in _command_parser(name)._actions for o in a.option_strings}
        positionals = [a.metavar for a in _command_parser(name)._actions if not a.option_strings]
        if "DATASET" in positionals:
            assert "--data" in options, name


def test_an_unknown_location_is_refused_listing_the_known_ones(tmp_path: Path, capsys) -> None:
    import scenes

    path = scenes.maneuver_scene().write(tmp_path / "scene.txt")
    assert cli_main(["prepare", str(path), "--location", "nowhere", "--out", str(tmp_path / "ds")]) == 2
    err = capsys.readouterr().err
    assert "--location nowhere: no such location; known: i80, us101" in err and "--allow-unknown-location" in err
    assert not (tmp_path / "ds").exists()
    assert cli_main(["realism", str(path), "--location", "nowhere"]) == 2
    assert cli_main(["prepare", str(path), "--location", "US-101", "--out", str(tmp_path / "us")]) == 0  # spelt freely
    capsys.readouterr()
    assert cli_main(["prepare", str(path), "--location", "nowhere", "--allow-unknown-location",
                     "--out", str(tmp_path / "ds")]) == 0
    capsys.readouterr()
    from trajpool.data.dataset import open_dataset

    assert open_dataset(tmp_path / "ds").recordings[0].location == "nowhere"


def test_export_to_names_the_output_format_and_format_still_works(tmp_path: Path, capsys, caplog) -> None:
    import torch

    from trajpool import export
    from trajpool.commands import export as command
    from trajpool.models import create_model
    from trajpool.models.checkpoint import model_state
    from trajpool.train.checkpoint import save_checkpoint

    assert command.FORMATS == export.FORMATS  # the command's choices are the exporter's
    torch.manual_seed(0)
    model = create_model("csp", maneuvers=True).eval()
    run = tmp_path / "run"
    run.mkdir()
    save_checkpoint(run / "best.pt", {"model": model_state(model), "feature_config": {"representation": "cartesian"}})
    assert cli_main(["export", str(run), "--to", "torchscript", "--out", str(tmp_path / "a.pt")]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1 and out.startswith(f"wrote {tmp_path / 'a.pt'} (torchscript)")
    with caplog.at_level(logging.WARNING):
        assert cli_main(["export", str(run), "--format", "torchscript", "--out", str(tmp_path / "b.pt")]) == 0
    assert (tmp_path / "b.pt").exists() and "--format is deprecated here" in caplog.text and "--to torchscript" in \
        caplog.text
    capsys.readouterr()
    with pytest.raises(SystemExit):  # one of them
        cli_main(["export", str(run)])
    with pytest.raises(SystemExit):
        cli_main(["export", str(run), "--to", "tflite"])
