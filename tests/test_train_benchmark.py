"""``trajpool benchmark`` end to end on the tiny dataset with two variants plus cv: tables, reuse."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from train_data import make_dataset
from trajpool.cli import main as cli_main


def test_benchmark_writes_tables_and_reuses_runs(tmp_path: Path, capsys) -> None:
    data = make_dataset(tmp_path / "ds")
    out = tmp_path / "bench"
    args = ["benchmark", "--data", str(data), "--out", str(out), "--models", "slstm,slstm_nomaneuver,cv",
            "--epochs", "1", "--max-steps", "4", "--stride", "5", "--eval-stride", "4", "--threads", "1",
            "batch_size=32", "model_args.enc_dim=16", "model_args.dec_dim=16"]
    assert cli_main(args) == 0
    for name in ("table1", "table2", "table3"):
        for ext in ("md", "csv", "json", "tex"):
            assert (out / f"{name}.{ext}").exists()
    readme = (out / "README.md").read_text()
    assert "torch" in readme and "python" in readme and "trajpool benchmark" in readme
    assert "train samples/s" in readme
    t1 = json.loads((out / "table1.json").read_text())
    slstm = t1["groups"][0]
    assert slstm["label"] == "S-LSTM" and all(v is not None for v in slstm["rmse_m"][0] + slstm["rmse_m"][1])
    assert t1["groups"][1]["rmse_m"] == [[None] * 5, [None] * 5]  # CSP not run: dashes, not zeros
    t2 = json.loads((out / "table2.json").read_text())
    assert t2["groups"][0]["columns"][-1] == "CV"
    res = json.loads((out / "results" / "cv.json").read_text())
    assert res["model"] == "cv" and res["stride"] == 4
    mtime = (out / "runs" / "slstm" / "last.pt").stat().st_mtime
    capsys.readouterr()
    assert cli_main(args) == 0  # second call reuses the finished runs
    assert (out / "runs" / "slstm" / "last.pt").stat().st_mtime == mtime
    # a different budget into the same folder is refused in one line
    assert cli_main(args[:-3] + ["batch_size=16"]) == 2


def _tiny(data: Path, out: Path, *extra: str) -> list[str]:
    return ["benchmark", "--data", str(data), "--out", str(out), "--epochs", "1", "--max-steps", "3",
            "--stride", "5", "--eval-stride", "4", "--threads", "1", "--bootstrap", "50", *extra,
            "batch_size=32", "model_args.enc_dim=16", "model_args.dec_dim=16"]


def test_benchmark_seeds_cross_scene_and_stale_runs(tmp_path: Path, capsys) -> None:
    from trajpool.evaluate.bootstrap import SampleErrors

    data = make_dataset(tmp_path / "ds")
    other = make_dataset(tmp_path / "unseen", seed=3)
    out = tmp_path / "bench"
    args = _tiny(data, out, "--models", "sgan,cv,cv_raw", "--seeds", "0,1", "--ensemble", "--test-data", str(other))
    assert cli_main(args) == 0
    for seed in (0, 1):  # one run and one evaluation per seed
        assert (out / "runs" / "sgan" / f"seed{seed}" / "best.pt").exists()
        per = json.loads((out / "results" / "per_seed" / "sgan" / f"seed{seed}.json").read_text())
        assert per["stride"] == 4 and per["versions"]["code"]["models"] >= 1
    res = json.loads((out / "results" / "sgan.json").read_text())
    assert res["seeds"] == [0, 1]
    overall = res["subsets"]["overall"]
    per_rmse = [json.loads((out / "results" / "per_seed" / "sgan" / f"seed{s}.json").read_text())
                ["subsets"]["overall"]["rmse"] for s in (0, 1)]
    for k in range(5):  # the mean over seeds, its sample sd, and an interval
        assert abs(overall["rmse"][k] - (per_rmse[0][k] + per_rmse[1][k]) / 2) < 1e-9
        assert abs(overall["rmse_std"][k] - abs(per_rmse[0][k] - per_rmse[1][k]) / 2 ** 0.5) < 1e-9
        lo, hi = overall["rmse_ci"][k]
        assert lo <= hi
    # every lane-change sample is evaluated, keep samples thinned by the test stride
    errors = SampleErrors.load(out / "results" / "per_seed" / "sgan" / "seed0.errors.npz")
    from trajpool.data.dataset import open_dataset

    ds = open_dataset(data)
    test = ds.split_indices("test")
    cls = np.asarray(ds.samples["cls"])[test]
    assert set(test[cls != 0]) <= set(errors.index.tolist())
    cv = json.loads((out / "results" / "cv.json").read_text())
    assert "seeds" not in cv or cv["seeds"] in ([], None)  # the baselines are evaluated once
    assert (out / "results" / "cv_raw.json").exists()
    # the cross-scene dataset: laid out like the main folder, with the ratio to CV
    cross = out / "cross" / "unseen"
    for name in ("table1", "table2", "table3"):
        assert (cross / f"{name}.md").exists() and (cross / f"{name}.json").exists()
    cres = json.loads((cross / "results" / "sgan.json").read_text())
    assert cres["data"] == str(other) and cres["seeds"] == [0, 1]
    ratio = json.loads((cross / "ratio_to_cv.json").read_text())
    ccv = json.loads((cross / "results" / "cv.json").read_text())
    want = cres["subsets"]["overall"]["rmse"][4] / ccv["subsets"]["overall"]["rmse"][4]
    assert abs(ratio["sgan"]["overall"][4] - want) < 1e-9
    assert ratio["cv"]["overall"] == [1.0] * 5
    # the layout's readers (the report, scripts/compare_benchmarks.py) find what was written
    from trajpool.benchmark import result_paths, results_folders, variant_errors
    from trajpool.errors import TrajpoolError

    assert results_folders(out) == {"test": out / "results", "unseen": cross / "results"}
    assert result_paths(cross / "results", "sgan", 1) == (cross / "results" / "per_seed" / "sgan" / "seed1.json",
                                                          cross / "results" / "per_seed" / "sgan" / "seed1.errors.npz")
    assert result_paths(out / "results", "cv") == (out / "results" / "cv.json", out / "results" / "cv.errors.npz")
    seeds = variant_errors(out / "results", "sgan")
    assert len(seeds) == 2 and np.array_equal(seeds[0].sq_err, errors.sq_err, equal_nan=True)
    assert len(variant_errors(out / "results", "cv")) == 1
    with pytest.raises(TrajpoolError, match="no errors of 'csp'"):
        variant_errors(out / "results", "csp")
    text = capsys.readouterr().out
    assert "Cross-scene: unseen" in text
    # --ensemble: the two seeds as one model, on every evaluated set, compared with its variant and cv
    members = [str(out / "runs" / "sgan" / f"seed{s}" / "best.pt") for s in (0, 1)]
    for where, src in ((out, data), (cross, other)):
        ens = json.loads((where / "results" / "sgan_ens2.json").read_text())
        assert ens["ensemble"] == members and ens["variant"] == ens["model"] == "sgan_ens2"
        assert len(ens["training"]["members"]) == 2 and ens["data"] == str(src)
        assert "sgan_ens2" in json.loads((where / "ratio_to_cv.json").read_text())
        pairs = {(r["a"], r["b"]) for r in json.loads((where / "pairs.json").read_text())}
        assert ("sgan_ens2", "sgan") in pairs  # and each physics baseline that is the strongest somewhere
        assert {b for a, b in pairs if a == "sgan_ens2"} - {"sgan"} <= {"cv", "cv_raw", "cv_speed", "ca"}
    assert cli_main(["evaluate", *members, "--data", str(other), "--stride", "4", "--json", "--bootstrap", "0"]) == 0
    alone = json.loads(capsys.readouterr().out)
    assert alone["subsets"]["overall"]["rmse"] == pytest.approx(
        json.loads((cross / "results" / "sgan_ens2.json").read_text())["subsets"]["overall"]["rmse"], rel=1e-6)
    ens_mtime = (out / "results" / "sgan_ens2.json").stat().st_mtime
    # a run recorded under another *evaluation* version is still current (the metrics never shape weights)
    cfg0 = out / "runs" / "sgan" / "seed0" / "config.json"
    rec = json.loads(cfg0.read_text())
    rec["versions"] = {**rec["versions"], "evaluation": rec["versions"]["evaluation"] + 1}
    cfg0.write_text(json.dumps(rec))
    mtime = (out / "runs" / "sgan" / "seed0" / "last.pt").stat().st_mtime
    assert cli_main(args) == 0
    assert (out / "runs" / "sgan" / "seed0" / "last.pt").stat().st_mtime == mtime
    assert (out / "results" / "sgan_ens2.json").stat().st_mtime == ens_mtime  # the ensemble's evaluation reused
    capsys.readouterr()
    assert cli_main(_tiny(data, tmp_path / "one", "--models", "sgan", "--ensemble")) == 2  # one seed: no ensemble
    assert "at least 2 training seeds" in capsys.readouterr().err
    # a run made by other code versions is refused with the command that removes it, never reused
    cfg_path = out / "runs" / "sgan" / "seed1" / "config.json"
    cfg = json.loads(cfg_path.read_text())
    cfg["versions"] = {**cfg["versions"], "models": cfg["versions"]["models"] - 1}
    cfg_path.write_text(json.dumps(cfg))
    assert cli_main(args) == 2
    err = capsys.readouterr().err
    assert "other versions" in err and "rm -r" in err and "seed1" in err


def test_benchmark_trains_another_recipes_variants(tmp_path: Path, capsys) -> None:
    """``--recipe trajpool``: its files reach the runs; the folder records which recipe made them."""
    data = make_dataset(tmp_path / "ds")
    out = tmp_path / "bench"
    assert cli_main(_tiny(data, out, "--recipe", "trajpool", "--models", "csp_nomaneuver,cv")) == 0
    train = json.loads((out / "runs" / "csp_nomaneuver" / "config.json").read_text())["train"]
    assert (train["model"], train["model_args"]["maneuvers"], train["lr"]) == ("csp", False, 3e-3)
    assert train["features"]["frame"] == "moving"
    assert (train["model_args"]["anchor"], train["model_args"]["lane_context"]) == ("speed", True)
    assert json.loads((out / "benchmark.json").read_text())["spec"]["recipe"] == "trajpool"
    assert "recipe trajpool, overrides batch_size=32" in (out / "README.md").read_text()
    capsys.readouterr()
    assert cli_main(_tiny(data, out, "--recipe", "trajpool", "--models", "csp_vr")) == 2
    assert "unknown variant(s) csp_vr of recipe trajpool; valid: slstm, slstm_nomaneuver" in capsys.readouterr().err


def test_benchmark_refuses_a_stale_dataset(tmp_path: Path, capsys) -> None:
    data = make_dataset(tmp_path / "ds")
    meta = json.loads((data / "meta.json").read_text())
    meta["versions"] = {**meta["versions"], "labels": 1}
    (data / "meta.json").write_text(json.dumps(meta))
    assert cli_main(_tiny(data, tmp_path / "bench", "--models", "cv")) == 2
    err = capsys.readouterr().err
    assert "trajpool prepare" in err and "labels 1 → " in err
    assert not (tmp_path / "bench" / "results" / "cv.json").exists()


def test_demo_retrains_a_stale_run(tmp_path: Path) -> None:
    """The demo owns its folders: a run made by other versions is trained again (on_stale="rebuild")."""
    from trajpool.benchmark import BenchmarkSpec, run_benchmark

    data = make_dataset(tmp_path / "ds")
    spec = BenchmarkSpec(data=str(data), out=str(tmp_path / "bench"), variants=("vlstm",), epochs=1, max_steps=2,
                         stride=5, eval_stride=4, threads=1, bootstrap=20, on_stale="rebuild",
                         overrides=("batch_size=32", "model_args.enc_dim=16", "model_args.dec_dim=16"))
    run_benchmark(spec)
    cfg_path = tmp_path / "bench" / "runs" / "vlstm" / "config.json"
    cfg = json.loads(cfg_path.read_text())
    cfg["versions"] = {**cfg["versions"], "training": 0}
    cfg_path.write_text(json.dumps(cfg))
    run_benchmark(spec)
    assert json.loads(cfg_path.read_text())["versions"]["training"] != 0  # retrained by the current code


def test_train_and_evaluate_refuse_a_stale_dataset(tmp_path: Path, capsys) -> None:
    data = make_dataset(tmp_path / "ds")
    meta = json.loads((data / "meta.json").read_text())
    meta["versions"] = {**meta["versions"], "heading": 1}
    (data / "meta.json").write_text(json.dumps(meta))
    run = tmp_path / "run"
    assert cli_main(["train", "--data", str(data), "--model", "vlstm", "--max-steps", "1", "--out", str(run)]) == 2
    assert cli_main(["evaluate", "cv", "--data", str(data)]) == 2
    err = capsys.readouterr().err
    assert err.count("trajpool prepare") == 2 and "heading 1 → " in err
    assert not (run / "last.pt").exists()


def test_scoped_overrides_apply_by_variant_or_representation() -> None:
    from trajpool.benchmark import BenchmarkSpec, scoped_overrides, variant_config
    from trajpool.errors import TrajpoolError

    variants = ("csp", "polar", "polar_vr", "polar_vr_nomaneuver", "slstm")
    over = ["lr=0.002", "cartesian:frame=moving", "polar_vr,slstm:maneuver_weight=0.5"]
    assert scoped_overrides(over, "csp", "cartesian", variants) == ["lr=0.002", "frame=moving"]
    assert scoped_overrides(over, "polar_vr_nomaneuver", "polar_vr", variants) == ["lr=0.002", "maneuver_weight=0.5"]
    assert scoped_overrides(over, "slstm", "cartesian", variants) == ["lr=0.002", "frame=moving", "maneuver_weight=0.5"]
    assert scoped_overrides(over, "polar", "polar", variants) == ["lr=0.002"]
    assert scoped_overrides(["data=C:/x=y"], "csp", "cartesian", variants) == ["data=C:/x=y"]  # a colon in the value
    with pytest.raises(TrajpoolError, match="unknown scope cartesan"):
        scoped_overrides(["cartesan:frame=moving"], "csp", "cartesian", variants)
    with pytest.raises(TrajpoolError, match="unknown scope sgan.*variants \\(csp, polar"):
        scoped_overrides(["sgan:lr=1"], "csp", "cartesian", variants)  # a scope names the recipe's variants
    spec = BenchmarkSpec(data="d", out="o", overrides=("cartesian:frame=moving",))
    assert variant_config(spec, "csp", 0).features.frame == "moving"
    assert variant_config(spec, "polar_vr", 0).features.frame == "fixed"
    with pytest.raises(TrajpoolError, match="unknown variant\\(s\\) csp_vr of recipe paper; valid: slstm, "):
        BenchmarkSpec(data="d", out="o", variants=("csp", "csp_vr"))


def test_a_dataset_prepared_again_in_the_same_folder_is_evaluated_again(tmp_path: Path) -> None:
    """An evaluation is reused only for the dataset it was made on: a cross-scene set prepared again at
    the same path (say, simulated again) is another dataset, and its results are computed again."""
    import time

    data = make_dataset(tmp_path / "ds")
    other = make_dataset(tmp_path / "unseen", seed=3)
    out = tmp_path / "bench"
    args = _tiny(data, out, "--models", "cv", "--test-data", str(other))
    assert cli_main(args) == 0
    result = out / "cross" / "unseen" / "results" / "cv.json"
    first = json.loads(result.read_text())
    main_mtime = (out / "results" / "cv.json").stat().st_mtime
    assert cli_main(args) == 0 and json.loads(result.read_text()) == first  # the same dataset: reused
    time.sleep(1.1)  # "created" has a resolution of one second
    make_dataset(tmp_path / "unseen", seed=4)
    assert cli_main(args) == 0
    again = json.loads(result.read_text())
    assert again["data_created"] != first["data_created"]
    assert again["subsets"]["overall"]["rmse"] != first["subsets"]["overall"]["rmse"]
    assert (out / "results" / "cv.json").stat().st_mtime == main_mtime  # the training scenes' results kept
