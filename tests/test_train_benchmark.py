"""``trajpool benchmark`` end to end on the tiny dataset with two variants plus cv: tables, reuse."""

from __future__ import annotations

import json
from pathlib import Path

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
