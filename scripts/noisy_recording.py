"""A copy of an NGSIM text recording with measurement noise: a stand-in for recorded traffic.

The simulator's tracks are exact; recorded ones are not. This writes the same recording with white
Gaussian noise of ``--sigma`` metres on both coordinates of every row (``Local_X``, ``Local_Y`` and
the matching ``Global_X``, ``Global_Y``), and ``--speed``:
- ``kept``: the speed column untouched (a recording whose speed is measured apart, as highD's);
- ``differenced``: the speed column replaced by the difference of the noisy y to the row before,
  clipped at 0 (what Deo's ``.mat`` files give, which carry no speed: ``readers/deo_mat.py``).
A sidecar ``.json`` next to the input (the simulator's) is copied next to the output, so ``prepare``
reads the same location and lane roles.

    .venv/bin/python scripts/noisy_recording.py out/benchmark/cross-sim/us101-sim-s21.txt \\
        out/noisy/us101-diff/us101-sim-s21.txt --sigma 0.15 --speed differenced
    trajpool prepare out/noisy/us101-diff/us101-sim-s21.txt --out out/noisy/us101-diff-ds split=test
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np
import pyarrow.csv as pacsv

from trajpool.constants import FT
from trajpool.data.readers._ngsim import NGSIM_COLUMNS
from trajpool.data.readers.deo_mat import _backward_derivative
from trajpool.data.writers import write_ngsim_text


def noisy_columns(cols: dict[str, np.ndarray], sigma: float, speed: str, seed: int) -> dict[str, np.ndarray]:
    """NGSIM columns (feet) with position noise of ``sigma`` m and the speed ``kept`` or ``differenced``."""
    order = np.lexsort((cols["Frame_ID"], cols["Vehicle_ID"]))
    out = {k: np.asarray(v)[order] for k, v in cols.items()}
    rng = np.random.default_rng(seed)
    n = len(order)
    for axis in ("X", "Y"):
        noise = rng.normal(0.0, sigma / FT, n)
        out[f"Local_{axis}"] = out[f"Local_{axis}"] + noise
        out[f"Global_{axis}"] = out[f"Global_{axis}"] + noise
    if speed == "differenced":  # exactly the Deo reader's speed: the 1-frame difference, clipped at 0
        veh = out["Vehicle_ID"]
        start = np.r_[True, veh[1:] != veh[:-1]]
        out["v_Vel"] = np.maximum(_backward_derivative(out["Local_Y"], out["Frame_ID"], start), 0.0)
    elif speed != "kept":
        raise ValueError(f"--speed must be kept or differenced, got {speed!r}")
    return out


def main(argv: list[str] | None = None) -> Path:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("src", type=Path, help="an NGSIM text file (the simulator's output)")
    p.add_argument("dst", type=Path, help="the noisy copy to write")
    p.add_argument("--sigma", type=float, default=0.15, help="position noise σ in metres (default 0.15)")
    p.add_argument("--speed", choices=("kept", "differenced"), default="kept")
    p.add_argument("--seed", type=int, default=1)
    a = p.parse_args(argv)
    table = pacsv.read_csv(a.src, read_options=pacsv.ReadOptions(column_names=list(NGSIM_COLUMNS)),
                           parse_options=pacsv.ParseOptions(delimiter=" ", ignore_empty_lines=True))
    cols = {c: table[c].to_numpy() for c in NGSIM_COLUMNS}
    a.dst.parent.mkdir(parents=True, exist_ok=True)
    write_ngsim_text(a.dst, noisy_columns(cols, a.sigma, a.speed, a.seed))
    sidecar = a.src.with_suffix(".json")
    if sidecar.exists():
        shutil.copyfile(sidecar, a.dst.with_suffix(".json"))
    print(f"{a.dst}: {len(cols['Vehicle_ID']):,} rows, σ = {a.sigma:g} m, speed {a.speed}")
    return a.dst


if __name__ == "__main__":
    main()
