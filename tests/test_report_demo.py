"""The demo's glue: benchmark arguments from the benchmark's own parser, the headline table, reuse."""

from __future__ import annotations

import json
from pathlib import Path

from trajpool.commands import demo
from trajpool.recipes import find_recipe


def test_benchmark_spec_carries_the_budget():
    spec = demo.benchmark_spec(Path("d"), Path("b"), demo.QUICK)
    assert (spec.data, spec.out) == ("d", "b")
    assert spec.epochs == demo.QUICK.epochs and spec.stride == demo.QUICK.stride
    assert spec.max_steps == demo.QUICK.max_steps and spec.seeds == demo.QUICK.train_seeds
    assert spec.eval_stride == demo.QUICK.eval_stride and spec.bootstrap == demo.QUICK.bootstrap
    assert spec.recipe == "trajpool" and spec.overrides == (f"val_stride={demo.QUICK.val_stride}",)
    assert spec.variants == find_recipe("trajpool").variants()  # every variant of the demo's recipe
    assert spec.on_stale == "rebuild" and not spec.seed_dirs  # one seed: runs/<variant>/ as before
    assert not spec.ensemble
    bench = demo.benchmark_spec(Path("d"), Path("b"), demo.BENCHMARK)
    assert bench.seed_dirs and len(bench.seeds) == 3  # the built-in benchmark: a run per seed
    assert bench.ensemble  # … and their ensemble


def test_the_builtin_benchmark_and_quick_flags_exclude_each_other(capsys):
    import pytest

    from trajpool.cli import build_parser

    args = build_parser("demo").parse_args(["demo", "--benchmark"])
    assert args.benchmark and not args.quick
    with pytest.raises(SystemExit):
        build_parser("demo").parse_args(["demo", "--benchmark", "--quick"])


def test_headline_prefers_table2_else_builds_an_overall_table(tmp_path):
    (tmp_path / "table2.md").write_text("**Table II.** x\n")
    assert demo.headline(tmp_path).startswith("**Table II.**")
    other = tmp_path / "other"
    (other / "cv").mkdir(parents=True)
    ev = {"model": "cv", "horizon": "deo", "subsets": {"overall": {"n": 3, "rmse": [1, 2, 3, 4, 5.5], "nll": [1] * 5,
                                                                    "ade": 1, "fde": 2}}}
    (other / "cv" / "evaluation.json").write_text(json.dumps(ev))
    text = demo.headline(other)
    assert "| cv | 3 | 1.00 | 2.00 | 3.00 | 4.00 | 5.50 |" in text


def test_prepare_is_reused_only_when_current(tmp_path, caplog):
    from train_data import make_dataset

    data = make_dataset(tmp_path / "data", per_lane=3, frames=120)
    with caplog.at_level("INFO", logger="trajpool.demo"):
        assert demo._prepare([tmp_path / "missing.txt"], data) == data  # no read of the (missing) input
    assert "reusing dataset" in caplog.text
    meta = json.loads((data / "meta.json").read_text())
    meta["versions"] = {**meta["versions"], "heading": 1}  # made by an older heading rule
    (data / "meta.json").write_text(json.dumps(meta))
    caplog.clear()
    from trajpool.errors import InputError

    with caplog.at_level("INFO", logger="trajpool.demo"):
        try:  # rebuilt, so the missing input is read (and refused): never silently reused
            demo._prepare([tmp_path / "missing.txt"], data)
            raise AssertionError("a stale dataset was reused")
        except InputError as exc:
            assert "missing.txt" in str(exc)
    assert "out of date (heading)" in caplog.text


def test_cross_scene_sets_are_prepared_all_test_and_passed_to_the_benchmark(tmp_path, monkeypatch):
    """Each cross-scene set: simulated with its own demand and lane-change model, all its samples test."""
    from dataclasses import replace

    from train_data import make_tracks
    from trajpool.data.dataset import open_dataset
    from trajpool.data.prepare import write_dataset

    calls = []

    def fake_simulate_scene(scene, seed, minutes, sim_dir, demand_scale=1.0, lc_model="sl2015"):
        calls.append((scene, seed, minutes, demand_scale, lc_model))
        return tmp_path / f"{scene}-{seed}.txt"

    def fake_prepare(paths, out, config=None, **kw):
        from trajpool.data.prepare import write_dataset

        return write_dataset(make_tracks(per_lane=3, frames=120), out, config)

    import trajpool.data.prepare

    monkeypatch.setattr(demo, "_simulate_scene", fake_simulate_scene)
    monkeypatch.setattr(trajpool.data.prepare, "prepare", fake_prepare)
    budget = replace(demo.QUICK, cross_scenes=(("us101", 21, 1.3, "lc2013"),), cross_minutes=3.0)
    training = open_dataset(write_dataset(make_tracks(per_lane=6, frames=200), tmp_path / "training"))
    sets = demo._cross_sets(budget, tmp_path, tmp_path / "training" / "lane_map.npz")
    assert calls == [("us101", 21, 3.0, 1.3, "lc2013")]
    assert [p.name for p in sets] == ["cross-us101-s21-d1.3-lc2013"]
    ds = open_dataset(sets[0])
    assert ds.config.split == "test" and len(ds.split_indices("test")) == ds.num_samples  # the map is given
    assert ds.lane_map.digest == training.lane_map.digest
    spec = demo.benchmark_spec(Path("d"), Path("b"), budget, tuple(sets))
    assert spec.test_data == (str(sets[0]),)
    assert demo.BENCHMARK.cross_scenes and all(lc == "lc2013" for *_, lc in demo.BENCHMARK.cross_scenes)


def test_a_scene_simulated_again_is_prepared_again(tmp_path, monkeypatch):
    """The demo reuses a prepared dataset only while its input files are as they were when it was made
    (size, modification time): a cross-scene file simulated again (e.g. with the LC2013 lane-change
    ramp) is prepared again, and an LC2013 file from before the ramp is simulated again."""
    import json
    import os

    import trajpool.data.prepare
    from train_data import make_tracks
    from trajpool.data.dataset import input_record, open_dataset
    from trajpool.data.prepare import write_dataset

    src = tmp_path / "scene.txt"
    src.write_text("rows\n")
    data = tmp_path / "data"
    write_dataset(make_tracks(per_lane=3, frames=120), data)
    meta = json.loads((data / "meta.json").read_text())
    meta["inputs"] = [input_record(src)]
    (data / "meta.json").write_text(json.dumps(meta))
    assert open_dataset(data).changed_inputs() == []
    prepared = []
    monkeypatch.setattr(trajpool.data.prepare, "prepare", lambda files, out, config=None: prepared.append(out) or out)
    split = open_dataset(data).config.split
    assert demo._prepare([src], data, split=split) == data and prepared == []  # reused
    src.write_text("other rows\n")
    os.utime(src, (1e9, 1e9))
    assert open_dataset(data).changed_inputs() == [str(src.resolve())]
    demo._prepare([src], data, split=split)
    assert prepared == [data]
    src.unlink()
    assert open_dataset(data).changed_inputs() == [str(src.resolve())]

    sims = []
    import trajpool.sim.simulate as sim

    class Result:
        path = tmp_path / "sim" / "us101-sim-s21.txt"

    monkeypatch.setattr(sim, "simulate", lambda *a, **kw: sims.append(kw) or Result())
    sim_dir = tmp_path / "sim"
    sim_dir.mkdir()
    (sim_dir / "us101-sim-s21.txt").write_text("x")
    sidecar = sim_dir / "us101-sim-s21.json"
    old = {"minutes": 10.0, "seed": 21, "demand_scale": 1.3, "lc_model": "lc2013", "warmup_s": 180.0}
    sidecar.write_text(json.dumps({"options": old}))  # from before the ramp: instantaneous changes
    demo._simulate_scene("us101", 21, 10.0, sim_dir, 1.3, "lc2013")
    assert len(sims) == 1
    sidecar.write_text(json.dumps({"options": {**old, "lc_duration_s": 3.0}}))
    assert demo._simulate_scene("us101", 21, 10.0, sim_dir, 1.3, "lc2013") == sim_dir / "us101-sim-s21.txt"
    assert len(sims) == 1  # reused


def test_the_recipe_reaches_each_variant_as_scoped():
    """The recipe's scoped options resolve to the variants they name: the moving frame for the Cartesian
    models only, the output in metres for Polar (with and without maneuvers) and not for Polar-Vr."""
    from trajpool.benchmark import variant_config

    spec = demo.benchmark_spec(Path("d"), Path("b"), demo.BENCHMARK)
    seen = {}
    for variant in ("polar", "polar_nomaneuver", "polar_vr", "polar_vr_nomaneuver", "csp", "slstm", "sgan", "vlstm"):
        cfg = variant_config(spec, variant, 0)
        seen[variant] = (cfg.model_args.output_space, cfg.features.frame, cfg.model_args.anchor, cfg.lr)
    assert {v: s[0] for v, s in seen.items()} == {
        "polar": "cartesian", "polar_nomaneuver": "cartesian", "polar_vr": "native", "polar_vr_nomaneuver": "native",
        "csp": "native", "slstm": "native", "sgan": "native", "vlstm": "native"}
    assert {v: s[1] for v, s in seen.items() if s[1] == "moving"} == {"csp": "moving", "slstm": "moving",
                                                                      "sgan": "moving", "vlstm": "moving"}
    assert all(s[2] == "speed" and s[3] == 3e-3 for s in seen.values())


def test_the_command_line_overrides_the_budget(capsys):
    """--stride / --max-steps / --minutes replace the budget's; the rest stays; a bad stride is refused
    before anything is simulated."""
    from trajpool.cli import build_parser
    from trajpool.cli import main as cli_main

    args = build_parser("demo").parse_args(["demo", "--benchmark", "--stride", "12", "--max-steps", "5000"])
    budget = demo.budget_from_args(args)
    assert (budget.stride, budget.max_steps) == (12, 5000)
    assert budget.scenes == demo.BENCHMARK.scenes and budget.train_seeds == demo.BENCHMARK.train_seeds
    assert demo.budget_from_args(build_parser("demo").parse_args(["demo", "--quick"])) == demo.QUICK
    assert demo.budget_from_args(build_parser("demo").parse_args(["demo", "--minutes", "2"])).minutes == 2
    assert cli_main(["demo", "--quick", "--stride", "0", "--out", "never-made"]) == 2
    assert "--stride must be ≥ 1, got 0" in capsys.readouterr().err
    assert not Path("never-made").exists()


def test_bad_budget_numbers_are_refused_and_the_sealed_sets_are_the_reported_ones(capsys):
    from trajpool.cli import build_parser
    from trajpool.cli import main as cli_main

    for argv, message in ((["--minutes", "0"], "--minutes must be > 0 (simulated minutes per scene), got 0"),
                          (["--minutes", "-3"], "--minutes must be > 0"),
                          (["--max-steps", "0"], "--max-steps must be ≥ 1"),
                          (["--quick", "--development"], "--development evaluates the development cross-scene sets")):
        assert cli_main(["demo", *argv, "--out", "never-made"]) == 2
        assert message in capsys.readouterr().err
        assert not Path("never-made").exists()
    bench = demo.budget_from_args(build_parser("demo").parse_args(["demo", "--benchmark"]))
    dev = demo.budget_from_args(build_parser("demo").parse_args(["demo", "--benchmark", "--development"]))
    assert bench.cross_scenes == demo.SEALED_SETS and dev.cross_scenes == demo.DEVELOPMENT_SETS
    assert {s[1] for s in demo.SEALED_SETS}.isdisjoint({s[1] for s in demo.DEVELOPMENT_SETS})
    assert [s[0::2] for s in demo.SEALED_SETS] == [s[0::2] for s in demo.DEVELOPMENT_SETS]  # the same settings
