"""scripts/compare_benchmarks.py: one variant of two benchmark folders, paired on the same samples."""

import json
from pathlib import Path

import numpy as np
import pytest

from trajpool.benchmark import result_paths, variant_errors
from trajpool.errors import TrajpoolError
from trajpool.evaluate.samples import SampleErrors


@pytest.fixture(scope="module")
def cmp(load_script):
    return load_script("compare_benchmarks")


def _errors(scale: float = 1.0, n: int = 60, index_shift: int = 0) -> SampleErrors:
    """60 samples of 12 vehicles, keep and left alternating by vehicle; squared errors grow with the step
    and differ per vehicle (so a bootstrap has spread); ``scale`` multiplies every squared error."""
    rng = np.random.default_rng(0)
    group = np.repeat(np.arange(12), n // 12)
    cls = np.where(group % 2 == 0, 0, 2).astype(np.int8)
    sq = (np.arange(1, 26, dtype=np.float32) * (1.0 + rng.random((n, 1)))).astype(np.float32)
    return SampleErrors(np.arange(n) + index_shift, cls, group, sq * scale, 1.0, np.array([30, 0, 30, 0]))


def _bench(root: Path, variant_scales: dict[str, list[float]], cross: tuple[str, ...] = (),
           seeds: tuple[int, ...] | None = None) -> Path:
    for results in [root / "results"] + [root / "cross" / c / "results" for c in cross]:
        for variant, scales in variant_scales.items():
            if variant == "cv":
                _errors(scales[0]).save(result_paths(results, "cv")[1])
                continue
            for seed, s in zip(seeds or range(len(scales)), scales):
                _errors(s).save(result_paths(results, variant, seed)[1])
    return root


def test_seeds_are_read_in_seed_order(tmp_path):
    """seed10 after seed2 (not by name), whatever order the files were written in."""
    root = _bench(tmp_path / "a", {"polar_vr": [10.0, 2.0, 1.0]}, seeds=(10, 2, 1))
    got = [float(e.sq_err[0, 0] / _errors().sq_err[0, 0]) for e in variant_errors(root / "results", "polar_vr")]
    assert got == pytest.approx([1.0, 2.0, 10.0])


def test_a_uniformly_better_option_is_measured_exactly(cmp, tmp_path):
    """B's squared errors are 0.81 × A's: its RMSE is 0.9 × A's everywhere, significantly better; the
    ratio to CV is A's RMSE over CV's, by hand."""
    a = _bench(tmp_path / "a", {"polar_vr": [1.0, 1.0], "cv": [4.0]}, cross=("us101",))
    b = _bench(tmp_path / "b", {"polar_vr": [0.81, 0.81]}, cross=("us101", "only-in-b"))
    table = cmp.compare(a, b, "polar_vr", n_boot=200)
    assert list(table) == ["seconds", "test", "us101"] and table["seconds"] == [3, 5]  # the sets both evaluated
    e = _errors()
    for subset in ("overall", "keep", "left"):
        rows = e.rows(subset)
        want = [float(np.sqrt(e.sq_err[rows, 5 * s - 1].astype(np.float64).mean())) for s in (3, 5)]
        r = table["test"][subset]
        np.testing.assert_allclose(r["a"]["rmse"], want, rtol=1e-6)
        np.testing.assert_allclose(r["b"]["rmse"], np.multiply(want, 0.9), rtol=1e-6)
        np.testing.assert_allclose(r["a"]["ratio"], [0.5, 0.5], rtol=1e-6)  # CV: 4 × the squared errors
        np.testing.assert_allclose(r["diff"], np.multiply(want, -0.1), rtol=1e-5)
        assert all(hi < 0 for _, hi in r["ci"])
        assert r["a"]["sd"] == [0.0, 0.0] and r["a"]["seeds"] == 2
    assert "merge" not in table["test"]  # no merge sample: no row
    assert table["test"]["left"]["vehicles"] == 6 and table["test"]["overall"]["samples"] == 60
    assert "| left | 6 |" in cmp.markdown(table, "a", "b") and "B better" in cmp.markdown(table, "a", "b")


def test_the_same_runs_tie_and_the_cli_writes_its_json(cmp, tmp_path, capsys):
    a = _bench(tmp_path / "a", {"polar_vr": [1.0, 1.1, 0.9], "cv": [2.0]})
    b = _bench(tmp_path / "b", {"polar_vr": [1.0, 1.1, 0.9]})
    out = tmp_path / "cmp.json"
    assert cmp.main([str(a), str(b), "--bootstrap", "100", "--json", str(out)]) == 0
    table = json.loads(out.read_text())
    assert table["test"]["overall"]["diff"] == [0.0, 0.0]
    lo, hi = table["test"]["overall"]["ci"][1]
    assert lo <= 0.0 <= hi
    assert table["test"]["overall"]["a"]["sd"][1] > 0
    assert "tie" in capsys.readouterr().out


def test_errors_name_what_is_missing_or_different(cmp, tmp_path, capsys):
    a = _bench(tmp_path / "a", {"polar_vr": [1.0], "cv": [1.0]})
    b = _bench(tmp_path / "b", {"csp": [1.0]})
    with pytest.raises(TrajpoolError, match="no errors of 'polar_vr'"):
        cmp.compare(a, b, "polar_vr")
    assert cmp.compare(a, b, "polar_vr", variant_b="csp", n_boot=0)["test"]["overall"]["diff"] == [0.0, 0.0]
    other = tmp_path / "c"
    _errors(index_shift=1).save(other / "results" / "per_seed" / "polar_vr" / "seed0.errors.npz")
    with pytest.raises(ValueError, match="same data with the same --eval-stride"):
        cmp.compare(a, other, "polar_vr")
    with pytest.raises(SystemExit) as exc:
        cmp.main([str(a), str(tmp_path / "nothing")])
    assert exc.value.code == 2 and "no errors of 'polar_vr'" in capsys.readouterr().err
    for bad in ("0,5", "3,six"):
        with pytest.raises(SystemExit) as exc:
            cmp.main([str(a), str(a), "--seconds", bad])
        assert exc.value.code == 2


def test_a_variant_against_cv_at_every_second(cmp, tmp_path, capsys):
    """``A A --variant cv --variant-b X``: X paired with CV in one folder, at the horizons asked for."""
    a = _bench(tmp_path / "a", {"polar_vr": [0.25, 0.25], "cv": [1.0]})
    assert cmp.main([str(a), str(a), "--variant", "cv", "--variant-b", "polar_vr", "--seconds", "3,4,5",
                     "--bootstrap", "100"]) == 0
    out = capsys.readouterr().out
    assert "B − A at 4 s" in out and "B better" in out
    table = cmp.compare(a, a, "cv", "polar_vr", n_boot=0, seconds=(1, 4))
    r = table["test"]["overall"]
    np.testing.assert_allclose(r["b"]["ratio"], [0.5, 0.5], rtol=1e-6)  # √0.25 of CV's RMSE
    np.testing.assert_allclose(r["diff"], np.multiply(r["a"]["rmse"], -0.5), rtol=1e-6)
