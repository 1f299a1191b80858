"""Recipes as files (``configs/<recipe>/``): their variants, each variant's resolved config, the errors."""

from __future__ import annotations

from dataclasses import asdict, replace
from pathlib import Path

import pytest

from trajpool.errors import TrajpoolError
from trajpool.evaluate.tables import PHYSICS
from trajpool.models import MODELS
from trajpool.models.config import ModelConfig
from trajpool.recipes import CONFIGS, find_recipe, known_recipes
from trajpool.train.config import TrainConfig

VARIANTS = ("slstm", "slstm_nomaneuver", "csp", "csp_nomaneuver", "sgan", "sgan_nomaneuver", "polar",
            "polar_nomaneuver", "polar_vr", "polar_vr_nomaneuver", "vlstm", "cv", "cv_raw", "cv_speed", "ca")
CARTESIAN = ("slstm", "slstm_nomaneuver", "csp", "csp_nomaneuver", "sgan", "sgan_nomaneuver", "vlstm")


def arg(cfg: TrainConfig, key: str) -> object:
    """One of ``model_args``, a dict of the keys given (or, typed, an object with every key)."""
    args = cfg.model_args
    return args.get(key) if isinstance(args, dict) else getattr(args, key)


def test_both_recipes_list_the_same_15_variants_in_table_order() -> None:
    assert CONFIGS == Path(__file__).resolve().parents[1] / "configs"
    assert {"paper", "trajpool"} <= set(known_recipes())
    for name in ("paper", "trajpool"):
        recipe = find_recipe(name)
        assert recipe.variants() == VARIANTS
        assert [v for v in VARIANTS if recipe.is_baseline(v)] == ["cv", "cv_raw", "cv_speed", "ca"]
        for variant in VARIANTS:
            cfg = recipe.config(variant)
            assert cfg.model == variant.removesuffix("_nomaneuver")
            assert cfg.model_args.maneuvers is (not variant.endswith("_nomaneuver") and variant not in PHYSICS)


def test_the_paper_recipe_is_trainconfigs_defaults() -> None:
    paper = find_recipe("paper")
    for variant in VARIANTS:
        cfg = paper.config(variant)
        assert cfg.model_args == ModelConfig(maneuvers=cfg.model_args.maneuvers), variant  # the switch alone
        assert asdict(cfg) == asdict(replace(TrainConfig(), model=cfg.model, model_args=cfg.model_args)), variant
    polar_vr = paper.config("polar_vr")
    assert (polar_vr.lr, polar_vr.model_args.maneuvers, polar_vr.features.frame) == (1e-3, True, "fixed")
    assert polar_vr.model_args == ModelConfig(maneuvers=True)


def test_trajpools_recipe_resolves_per_variant() -> None:
    trajpool = find_recipe("trajpool")
    csp = trajpool.config("csp")
    assert csp.features.frame == "moving" and csp.lr == 3e-3 and csp.maneuvers_in_mse is True
    assert (arg(csp, "anchor"), arg(csp, "lane_context")) == ("speed", True)
    assert arg(csp, "output_space") in (None, "native")  # not given: the model's own
    polar = trajpool.config("polar")
    assert [arg(polar, k) for k in ("anchor", "lane_context", "output_space")] == ["speed", True, "cartesian"]
    assert polar.features.frame == "fixed" and polar.lr == 3e-3
    assert arg(trajpool.config("polar_nomaneuver"), "output_space") == "cartesian"
    assert arg(trajpool.config("polar_vr"), "output_space") in (None, "native")  # not given: the model's own
    assert [v for v in VARIANTS if trajpool.config(v).features.frame == "moving"] == list(CARTESIAN)


def test_overrides_come_last_and_merge_into_tables() -> None:
    polar = find_recipe("trajpool").config("polar", ["model_args.enc_dim=16", "lr=5e-4", "features.frame=fixed"])
    assert [arg(polar, k) for k in ("anchor", "lane_context", "output_space")] == ["speed", True, "cartesian"]
    assert arg(polar, "enc_dim") in ("16", 16) and polar.lr == 5e-4
    assert find_recipe("trajpool").config("csp", ["frame=fixed"]).features.frame == "fixed"  # the flat alias
    assert find_recipe("paper").config("csp", ["maneuvers=false"]).model_args.maneuvers is False


def test_errors_name_the_recipe_and_what_is_valid(tmp_path: Path) -> None:
    with pytest.raises(TrajpoolError, match=r"no recipe 'papr'.*known: .*paper.*trajpool"):
        find_recipe("papr")
    with pytest.raises(TrajpoolError, match=r"recipe trajpool .* has no variant 'polar_rv'; its variants: slstm, "):
        find_recipe("trajpool").config("polar_rv")
    with pytest.raises(TrajpoolError, match="has no variant 'recipe'"):
        find_recipe("paper").file("recipe")
    with pytest.raises(TrajpoolError, match="recipe trajpool, variant csp: .*unknown config key"):
        find_recipe("trajpool").config("csp", ["learning_rate=1"])
    mine = tmp_path / "mine"
    mine.mkdir()
    with pytest.raises(TrajpoolError, match="no variant files"):
        find_recipe(mine).variants()
    (mine / "recipe.toml").write_text("learning_rate = 1\n")
    (mine / "fast.toml").write_text('model = "csp"\n')
    with pytest.raises(TrajpoolError, match=r"recipe mine \(.*recipe.toml\): unknown config key\(s\) learning_rate"):
        find_recipe(mine).config("fast")
    (mine / "recipe.toml").write_text("lr = [\n")
    with pytest.raises(TrajpoolError, match="recipe mine: .*recipe.toml: invalid TOML"):
        find_recipe(mine).config("fast")


def test_a_folder_or_a_single_file_is_a_recipe(tmp_path: Path) -> None:
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "fast.toml").write_text('model = "csp"\nmaneuvers = true\n')  # no recipe.toml: TrainConfig's defaults
    (mine / "slow.toml").write_text('model = "csp"\nlr = 1e-4\n')
    recipe = find_recipe(str(mine))
    assert recipe.name == "mine" and recipe.variants() == ("fast", "slow") and recipe.shared is None
    assert (recipe.config("fast").model_args.maneuvers, recipe.config("slow").lr) == (True, 1e-4)
    one = find_recipe(mine / "slow.toml")
    assert one.name == "slow" and one.variants() == ("slow",) and one.config("slow").lr == 1e-4
    with pytest.raises(TrajpoolError, match="its variants: slow"):
        one.config("fast")


def test_the_digest_follows_the_settings_not_the_comments(tmp_path: Path) -> None:
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "a.toml").write_text('model = "csp"\n')
    before = find_recipe(mine).digest()
    (mine / "a.toml").write_text('# a comment\nmodel = "csp"\n')
    assert find_recipe(mine).digest() == before
    (mine / "recipe.toml").write_text("lr = 3e-3\n")
    assert find_recipe(mine).digest() != before
    assert find_recipe("paper").digest() != find_recipe("trajpool").digest()


def _train_config(*argv: str) -> TrainConfig:
    from trajpool.cli import build_parser
    from trajpool.commands.train import build_config

    return build_config(build_parser("train").parse_args(["train", "--data", "D", "--out", "O", *argv]))


def test_train_takes_every_variant_that_benchmark_takes(tmp_path: Path) -> None:
    """``--model`` names a model as before, or a variant of ``--recipe`` (default paper)."""
    from trajpool.benchmark import BenchmarkSpec, variant_config

    plain = _train_config("--model", "csp")
    assert (plain.model, plain.model_args.maneuvers) == ("csp", None)
    for recipe in ("paper", "trajpool"):
        spec = BenchmarkSpec(data="D", out="O", recipe=recipe)
        for variant in find_recipe(recipe).variants():
            if find_recipe(recipe).is_baseline(variant):
                continue
            cfg = _train_config("--recipe", recipe, "--model", variant)
            assert asdict(replace(cfg, out="")) == asdict(replace(variant_config(spec, variant, 0), out="")), variant
            if variant not in MODELS.names():  # no model of that name: the paper's variant without --recipe
                assert _train_config("--model", variant) == _train_config("--recipe", "paper", "--model", variant)
    vr = _train_config("--model", "polar_vr_nomaneuver", "--epochs", "2", "lr=5e-4")
    assert (vr.model, vr.model_args.maneuvers, vr.lr, vr.mse_epochs, vr.nll_epochs) == ("polar_vr", False, 5e-4, 1, 1)
    ours = _train_config("--recipe", "trajpool", "--model", "polar_vr", "--seed", "3")
    assert (ours.model, ours.lr, arg(ours, "anchor"), ours.seed) == ("polar_vr", 3e-3, "speed", 3)
    one = tmp_path / "fast.toml"
    one.write_text('model = "csp"\nlr = 2e-3\n')
    assert _train_config("--recipe", str(one)) == _train_config("--config", str(one))  # a file: as --config
    assert _train_config("--recipe", str(one), "--model", "sgan").model == "sgan"


def test_train_names_what_is_valid() -> None:
    with pytest.raises(TrajpoolError, match=r"--model polar_rv: neither a model \(ca, csp, .*\) nor a variant "
                                            r"of recipe paper \(slstm, "):
        _train_config("--model", "polar_rv")
    with pytest.raises(TrajpoolError, match=r"--model csp_vr: a variant of recipe trajpool \(slstm, "):
        _train_config("--recipe", "trajpool", "--model", "csp_vr")
    with pytest.raises(TrajpoolError, match="name the variant with --model"):
        _train_config("--recipe", "trajpool")
    with pytest.raises(TrajpoolError, match="not both"):
        _train_config("--recipe", "trajpool", "--config", "x.toml", "--model", "csp")
    with pytest.raises(TrajpoolError, match="no recipe 'nope'"):
        _train_config("--recipe", "nope", "--model", "csp")
