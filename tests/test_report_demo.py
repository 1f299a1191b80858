"""The demo's glue: benchmark arguments from the benchmark's own parser, the headline table, reuse."""

from __future__ import annotations

import json
from pathlib import Path

from trajpool.commands import demo


def test_benchmark_spec_carries_the_budget():
    spec = demo.benchmark_spec(Path("d"), Path("b"), demo.QUICK)
    assert (spec.data, spec.out) == ("d", "b")
    assert spec.epochs == demo.QUICK.epochs and spec.stride == demo.QUICK.stride
    assert spec.max_steps == demo.QUICK.max_steps and spec.seeds == demo.QUICK.train_seeds
    assert spec.eval_stride == demo.QUICK.eval_stride and spec.bootstrap == demo.QUICK.bootstrap
    assert spec.overrides == (f"val_stride={demo.QUICK.val_stride}", *demo.MODEL_OVERRIDES)
    assert spec.on_stale == "rebuild" and not spec.seed_dirs  # one seed: runs/<variant>/ as before
    bench = demo.benchmark_spec(Path("d"), Path("b"), demo.BENCHMARK)
    assert bench.seed_dirs and len(bench.seeds) == 3  # the built-in benchmark: a run per seed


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
    assert "other versions (heading)" in caplog.text
