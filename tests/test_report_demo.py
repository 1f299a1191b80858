"""The demo's glue: benchmark arguments from the benchmark's own parser, the headline table, reuse."""

from __future__ import annotations

import json
from pathlib import Path

from trajpool.commands import demo


def test_benchmark_argv_uses_the_budget_flags_the_benchmark_offers():
    argv = demo.benchmark_argv(Path("d"), Path("b"), demo.QUICK)
    assert argv[:5] == ["benchmark", "--data", "d", "--out", "b"]
    n_over = 1 + len(demo.MODEL_OVERRIDES)
    assert argv[-n_over:] == [f"val_stride={demo.QUICK.val_stride}", *demo.MODEL_OVERRIDES]
    flags = dict(zip(argv[5:-n_over:2], argv[6:-n_over:2]))
    assert flags["--epochs"] == str(demo.QUICK.epochs) and flags["--stride"] == str(demo.QUICK.stride)
    assert flags["--max-steps"] == str(demo.QUICK.max_steps) and flags["--seed"] == str(demo.SEED)
    from trajpool.cli import build_parser

    args = build_parser("benchmark").parse_args(argv)  # the real parser accepts every flag
    assert args.epochs == demo.QUICK.epochs and args.overrides == [f"val_stride={demo.QUICK.val_stride}",
                                                                 "model_args.anchor=cv"]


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


def test_prepare_is_reused_when_the_dataset_exists(tmp_path, caplog):
    data = tmp_path / "data"
    data.mkdir()
    (data / "meta.json").write_text("{}")
    with caplog.at_level("INFO", logger="trajpool.demo"):
        assert demo._prepare([tmp_path / "missing.txt"], data) == data  # no read of the (missing) input
    assert "reusing dataset" in caplog.text
