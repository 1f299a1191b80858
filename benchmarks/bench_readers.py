"""Reader speed: raw NGSIM text rows/s (median of N), single-space, padded and gzip files, + cleaning.

    .venv/bin/python benchmarks/bench_readers.py [--rows 1500000] [--dir /tmp/trajpool-bench] [--repeats 3]

The synthetic file (a US-101-like 15-minute recording: ~2,300 vehicles, consecutive 10 Hz frames,
12 ft lanes) is written once and reused. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np

from trajpool.data.cleaning import clean
from trajpool.data.readers import read_tracks
from trajpool.data.readers.ngsim_text import NGSIM_COLUMNS
from trajpool.data.writers import write_ngsim_text


def synthetic_columns(rows: int, seed: int = 0) -> dict[str, np.ndarray]:
    """NGSIM columns (feet, ft/s) of ~``rows`` rows: vehicles entering every 0.4 s, 65 s each."""
    rng = np.random.default_rng(seed)
    per = 650
    n_veh = max(1, rows // per)
    veh = np.repeat(np.arange(1, n_veh + 1), per)
    k = np.tile(np.arange(per), n_veh)
    frame = veh * 4 + k
    lane = np.repeat(rng.integers(1, 7, n_veh), per)
    speed = np.repeat(rng.uniform(20, 60, n_veh), per)
    cols = {c: np.zeros(len(veh)) for c in NGSIM_COLUMNS}
    cols.update(Vehicle_ID=veh, Frame_ID=frame, Total_Frames=np.full(len(veh), per),
                Global_Time=1118847000000 + frame * 100, Local_X=(lane - 0.5) * 12 + rng.normal(0, 0.5, len(veh)),
                Local_Y=k * speed / 10, Global_X=6451000 + rng.uniform(0, 1000, len(veh)),
                Global_Y=1873000 + rng.uniform(0, 1000, len(veh)), v_Length=np.full(len(veh), 14.5),
                v_Width=np.full(len(veh), 6.0), v_Class=np.full(len(veh), 2), v_Vel=speed,
                v_Acc=rng.normal(0, 2, len(veh)), Lane_ID=lane, Space_Headway=rng.uniform(0, 200, len(veh)),
                Time_Headway=rng.uniform(0, 10, len(veh)))
    return cols


def write_combined_csv(path: Path, cols: dict[str, np.ndarray]) -> None:
    """The 18 columns + O_Zone … Location, as the combined NGSIM CSV export."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    n = len(cols["Vehicle_ID"])
    data = {c: cols[c] for c in NGSIM_COLUMNS}
    for extra in ("O_Zone", "D_Zone", "Int_ID", "Section_ID", "Direction", "Movement"):
        data[extra] = np.zeros(n, np.int64)
    data["Location"] = np.full(n, "us-101")
    pacsv.write_csv(pa.table(data), path)


def _median_time(fn, repeats: int) -> tuple[float, float]:
    """Median wall seconds and median CPU seconds (all threads) of ``fn()``."""
    wall, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return statistics.median(wall), statistics.median(cpu)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=1_500_000)
    ap.add_argument("--dir", type=Path, default=Path("/tmp/trajpool-bench"))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--variants", nargs="+", default=["single", "padded", "gzip", "csv"],
                    choices=["single", "padded", "gzip", "csv"])
    args = ap.parse_args()
    args.dir.mkdir(parents=True, exist_ok=True)
    plain = args.dir / f"us101-0750-0805-{args.rows}.txt"
    if not plain.exists():
        write_ngsim_text(plain, synthetic_columns(args.rows))
    files = {"single": plain}
    if "padded" in args.variants:  # original-NGSIM-like: runs of blanks, leading blanks, CRLF
        files["padded"] = args.dir / f"padded2-{args.rows}.txt"
        if not files["padded"].exists():  # "  f1   f2 …   f18  \r\n" per line
            body = plain.read_bytes().replace(b" ", b"   ").replace(b"\n", b"  \r\n  ")
            files["padded"].write_bytes(b"  " + body[:-2])
    if "gzip" in args.variants:
        files["gzip"] = args.dir / f"us101-0750-0805-{args.rows}.txt.gz"
        if not files["gzip"].exists():
            files["gzip"].write_bytes(gzip.compress(plain.read_bytes(), compresslevel=6))
    if "csv" in args.variants:  # the combined export: header, 25 columns, a Location column
        files["csv"] = args.dir / f"ngsim-combined-{args.rows}.csv"
        if not files["csv"].exists():
            write_combined_csv(files["csv"], synthetic_columns(args.rows))
    table = read_tracks(plain)
    n = len(table)
    result: dict = {"rows": n, "cpu_count": os.cpu_count(), "repeats": args.repeats, "read": {}}
    for name in args.variants:
        f = files[name]
        secs, cpu = _median_time(lambda f=f: read_tracks(f), args.repeats)
        result["read"][name] = {"file_mb": round(f.stat().st_size / 1e6, 1), "seconds": round(secs, 3),
                                "cpu_seconds": round(cpu, 3), "rows_per_s": round(n / secs)}
    secs, cpu = _median_time(lambda: clean(table), args.repeats)
    result["clean"] = {"seconds": round(secs, 3), "cpu_seconds": round(cpu, 3), "rows_per_s": round(n / secs)}
    result["load_average"] = [round(x, 2) for x in os.getloadavg()]  # other processes share the cores
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
