"""``key=value`` overrides among the flags: one rule (``trajpool.cli.split_overrides``) for ``train``,
``prepare`` and ``benchmark``, and each command's parse through its real parser."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import pytest

from trajpool.cli import accept_overrides, build_parser, is_override, split_overrides


@pytest.fixture
def here(tmp_path: Path, monkeypatch) -> Path:
    """A working folder holding a file ``a.txt`` and a folder ``lr=1`` (a path that looks like an override)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a.txt").write_text("")
    (tmp_path / "lr=1").mkdir()
    return tmp_path


@pytest.mark.parametrize("token", ["lr=5e-4", "model_args.anchor=cv", "batch_size=", "_x=1",
                                   "cartesian:frame=moving", "csp,sgan:lr=1e-3", "polar_vr:model_args.anchor=cv",
                                   "device=cuda:0", "model_args.x=a=b", "data=/a:b=c", "out=my run"])
def test_overrides(token: str, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert is_override(token)


@pytest.mark.parametrize("token", ["lr", "=1", "1x=2", "a..b=1", "a.=1", ".a=1", "-x=1", "--out=x", "sub/x=1.txt",
                                   "./lr=1", ":x=1", "a,:x=1", "a:b:c=1", "a b=1", "lr =1", "a-b=1", "cs-p:lr=1"])
def test_not_overrides(token: str, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert not is_override(token)


def test_an_existing_path_is_never_an_override(here: Path) -> None:
    assert not is_override("lr=1") and is_override("lr=2")
    assert split_overrides(["a.txt", "lr=1", "lr=2"]) == (["a.txt", "lr=1"], ["lr=2"])
    assert split_overrides([str(here / "lr=1")]) == ([str(here / "lr=1")], [])


def test_flags_before_after_and_among_overrides(here: Path) -> None:
    values = {"--data": 1, "--amp": 0, "--out": 1}
    tokens = ["lr=2", "--data", "D", "stride=5", "--amp", "seed=3", "--out", "O", "cartesian:frame=moving"]
    assert split_overrides(tokens, values) == (["--data", "D", "--amp", "--out", "O"],
                                               ["lr=2", "stride=5", "seed=3", "cartesian:frame=moving"])
    assert split_overrides(["--data", "D"], values) == (["--data", "D"], [])
    assert split_overrides(["a=1", "b=2"], values) == ([], ["a=1", "b=2"])
    assert split_overrides(["--out=x=1", "x=2"], values) == (["--out=x=1"], ["x=2"])


def test_the_value_of_an_option_stays_with_it(here: Path) -> None:
    values = {"--out": 1, "--seed": 1, "--stride": 1, "--amp": 0, "--test-data": 0, "--pair": 2}
    assert split_overrides(["--out", "lr=2", "lr=3"], values) == (["--out", "lr=2"], ["lr=3"])
    assert split_overrides(["--amp", "lr=2"], values) == (["--amp"], ["lr=2"])  # a flag takes no value
    assert split_overrides(["--pair", "a=1", "b=2", "c=3"], values) == (["--pair", "a=1", "b=2"], ["c=3"])
    assert split_overrides(["--ou", "lr=2"], values) == (["--ou", "lr=2"], [])  # an abbreviation, as argparse
    assert split_overrides(["--s", "lr=2"], values) == (["--s"], ["lr=2"])  # ambiguous: no option
    assert split_overrides(["--out", "--amp", "lr=2"], values) == (["--out", "--amp"], ["lr=2"])
    # a list option's values end at the first override
    assert split_overrides(["--test-data", "A", "B", "lr=2", "C"], values) == (["--test-data", "A", "B", "C"],
                                                                               ["lr=2"])


def test_double_dash_has_no_special_meaning() -> None:
    assert split_overrides(["--", "lr=2", "x"], {"--out": 1}) == (["--", "x"], ["lr=2"])


def test_accept_overrides_needs_the_command_parser() -> None:
    with pytest.raises(TypeError):
        accept_overrides(argparse.ArgumentParser())


def _parse(*argv: str) -> dict:
    args = vars(build_parser(argv[0]).parse_args(list(argv)))
    args.pop("_run")
    return args


TRAIN_DEFAULTS = dict(command="train", verbose=False, quiet=False, data=None, model=None, recipe=None, config=None,
                      out=None,
                      epochs=None, max_steps=None, resume=None, device=None, amp=False, stride=None, seed=None,
                      overrides=[])


def test_train_parses_as_before(here: Path) -> None:
    # tests/test_train.py's command lines
    assert _parse("train", "--data", "D", "--model", "vlstm", "--out", "O", "lr=-1") == \
        {**TRAIN_DEFAULTS, "data": "D", "model": "vlstm", "out": "O", "overrides": ["lr=-1"]}
    assert _parse("train", "--data", "D", "--config", "c.toml", "--out", "O", "--epochs", "1", "--stride", "6",
                  "batch_size=64", "threads=1", "val_stride=12", "model_args.enc_dim=16", "model_args.dec_dim=16") == \
        {**TRAIN_DEFAULTS, "data": "D", "config": "c.toml", "out": "O", "epochs": 1, "stride": 6,
         "overrides": ["batch_size=64", "threads=1", "val_stride=12", "model_args.enc_dim=16", "model_args.dec_dim=16"]}
    assert _parse("train", "--resume", "R", "--max-steps", "3") == {**TRAIN_DEFAULTS, "resume": "R", "max_steps": 3}
    # overrides anywhere, a flag's value that looks like one, an unknown word kept for the config's error
    assert _parse("train", "lr=2", "--data", "D", "stride=5", "--out", "O", "batch_size=3", "--amp", "seed=3") == \
        {**TRAIN_DEFAULTS, "data": "D", "out": "O", "amp": True,
         "overrides": ["lr=2", "stride=5", "batch_size=3", "seed=3"]}
    assert _parse("train", "--out", "lr=2", "--data", "lr=1", "device=cuda:0") == \
        {**TRAIN_DEFAULTS, "data": "lr=1", "out": "lr=2", "overrides": ["device=cuda:0"]}
    assert _parse("train", "--data", "D", "foo", "--out", "O", "lr=2")["overrides"] == ["foo", "lr=2"]


PREPARE_DEFAULTS = dict(command="prepare", verbose=False, quiet=False, out="DS", fmt=None, location=None, config=None,
                        strict=False, allow_unknown_location=False, overrides=[])


def test_prepare_parses_as_before(here: Path) -> None:
    # tests/test_store.py's command lines: items are the paths, args.overrides the rest (split_items before)
    assert _parse("prepare", "a.txt", "--out", "DS", "lat_label=deo", "split=random_vehicle") == \
        {**PREPARE_DEFAULTS, "items": ["a.txt"], "overrides": ["lat_label=deo", "split=random_vehicle"]}
    assert _parse("prepare", "a.txt", "d_lon=20", "--out", "DS", "--config", "p.toml", "--location", "us101",
                  "--format", "ngsim_text") == \
        {**PREPARE_DEFAULTS, "items": ["a.txt"], "config": "p.toml", "location": "us101", "fmt": "ngsim_text",
         "overrides": ["d_lon=20"]}
    assert _parse("prepare", "a.txt", "--out", "DS", "--strict") == {**PREPARE_DEFAULTS, "items": ["a.txt"],
                                                                     "strict": True}
    # paths among the flags, an existing folder named like an override, one with '=' that is no override
    assert _parse("prepare", "--out", "DS", "a.txt", "lr=1", "split=highd", "--strict", "lat_label=deo",
                  "sub/x=1.txt") == \
        {**PREPARE_DEFAULTS, "items": ["a.txt", "lr=1", "sub/x=1.txt"], "strict": True,
         "overrides": ["split=highd", "lat_label=deo"]}


def _spec(*argv: str) -> dict:
    from trajpool.commands.benchmark import spec_from_args

    spec = dataclasses.asdict(spec_from_args(build_parser("benchmark").parse_args(["benchmark", *argv])))
    spec.pop("command")
    return spec


def test_benchmark_parses_as_before(here: Path) -> None:
    from trajpool.recipes import find_recipe

    # tests/test_train_benchmark.py's command lines
    tiny = ["--data", "D", "--out", "B", "--epochs", "1", "--max-steps", "3", "--stride", "5", "--eval-stride", "4",
            "--threads", "1", "--bootstrap", "50"]
    kv = ["batch_size=32", "model_args.enc_dim=16", "model_args.dec_dim=16"]
    base = dict(data="D", out="B", recipe="paper", variants=("sgan", "cv", "cv_raw"), seeds=(0, 1), seed_dirs=True,
                epochs=1, max_steps=3, stride=5, eval_stride=4, device="cpu", threads=1, overrides=tuple(kv),
                test_data=("U",), bootstrap=50, ci_seed=0, ensemble=False, on_stale="refuse")
    assert _spec(*tiny, "--models", "sgan,cv,cv_raw", "--seeds", "0,1", "--test-data", "U", *kv) == base
    assert _spec(*tiny, "--models", "sgan,cv,cv_raw", "--seeds", "0,1", "--ensemble", "--test-data", "U", *kv) == \
        dict(base, ensemble=True)
    assert _spec(*tiny, "--models", "sgan,cv,cv_raw", "--seeds", "0,1", *kv, "--test-data", "U") == base
    # overrides after the test sets (once taken by --test-data, split out by spec_from_args), scoped ones
    spec = _spec("--data", "D", "--out", "B", "--test-data", "U", "V", "lr=2", "cartesian:frame=moving",
                 "--seed", "2", "csp,sgan:lr=3")
    assert spec == dict(base, variants=find_recipe("paper").variants(), seeds=(2,), seed_dirs=False, epochs=None,
                        max_steps=None, stride=1, eval_stride=1, threads=None, bootstrap=1000, test_data=("U", "V"),
                        overrides=("lr=2", "cartesian:frame=moving", "csp,sgan:lr=3"))
    # a test set in a folder named like an override stays a test set
    assert _spec("--data", "D", "--out", "B", "--test-data", "U", "lr=1", "lr=2")["test_data"] == ("U", "lr=1")
    # another recipe: its variants, and --models chooses among them
    trajpool = _spec("--data", "D", "--out", "B", "--recipe", "trajpool")
    assert trajpool["recipe"] == "trajpool" and trajpool["variants"] == find_recipe("trajpool").variants()
    chosen = _spec("--data", "D", "--out", "B", "--recipe", "trajpool", "--models", "polar_vr_nomaneuver,cv")
    assert chosen["variants"] == ("polar_vr_nomaneuver", "cv")
