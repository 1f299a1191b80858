"""Memory: a prepared dataset is memory-mapped, and training reads it without loading it.

- every array of ``open_dataset`` is a read-only ``np.memmap`` (nothing is read until used);
- in a fresh process, opening a ~0.6 M-row dataset, building the batch assembler and assembling
  batches from all over it grows the private (anonymous) memory by a small fraction of the
  dataset's size on disk: the assembler's one packed copy (16 bytes per row: x, y, speed, heading
  as float32) and the batches; the rest stays file-backed pages the kernel can drop.
The full-size figures (6 M rows, prepare and one epoch) are in ``benchmarks/bench_memory.py``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from trajpool.data.store import open_dataset

ROOT = Path(__file__).resolve().parents[1]


def test_open_dataset_memory_maps_every_array_read_only(tmp_path: Path):
    from train_data import make_dataset

    ds = open_dataset(make_dataset(tmp_path / "ds", per_lane=2, frames=120))
    groups = {"tracks": ds.tracks, "track_index": ds.track_index, "samples": ds.samples,
              "neighbours": ds.neighbours, "lane_changes": ds.lane_change_events}
    n = 0
    for g, arrays in groups.items():
        for name, arr in arrays.items():
            assert isinstance(arr, np.memmap), f"{g}/{name} is loaded, not memory-mapped"
            assert not arr.flags.writeable, f"{g}/{name} is writable"
            n += 1
    assert n >= 20
    with pytest.raises(ValueError):
        ds.tracks["x"][0] = 1.0


CHILD = textwrap.dedent('''
    import json, sys
    import numpy as np
    import torch
    sys.path.insert(0, sys.argv[2])
    from bench_memory import _status_kib
    from trajpool.data.batch import BatchAssembler, FeatureConfig
    from trajpool.data.store import open_dataset

    def kib(key):
        return _status_kib((key,))[key]

    torch.set_num_threads(1)
    before = kib("RssAnon")
    ds = open_dataset(sys.argv[1])
    asm = BatchAssembler(ds, FeatureConfig(representation="polar_vr", neighbourhood="distance"))
    rng = np.random.default_rng(0)
    peak = kib("RssAnon")
    for _ in range(30):  # batches from all over the dataset
        b = asm(np.sort(rng.choice(ds.num_samples, 256, replace=False)))
        peak = max(peak, kib("RssAnon"))
    print(json.dumps({"anon_growth_kib": peak - before, "rss_file_kib": kib("RssFile"),
                      "rows": int(len(ds.tracks["x"])), "samples": ds.num_samples}))
''')


def test_training_batches_do_not_load_the_dataset(tmp_path: Path):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from bench_data import synthetic_table
    finally:
        sys.path.pop(0)
    from trajpool.data.store import write_dataset

    out = write_dataset(synthetic_table(600_000, seed=1, n_frames=3600), tmp_path / "big")
    size_kib = sum(f.stat().st_size for f in out.rglob("*") if f.is_file()) / 1024
    proc = subprocess.run([sys.executable, "-c", CHILD, str(out), str(ROOT / "benchmarks")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    packed = r["rows"] * 16 / 1024  # the assembler's float32 (x, y, speed, heading) per row
    print(f"\n[hardening memory] dataset {size_kib / 1024:.0f} MiB on disk, {r['rows']:,} rows: private memory "
          f"+{r['anon_growth_kib'] / 1024:.0f} MiB (packed copy {packed / 1024:.0f} MiB), "
          f"file-backed {r['rss_file_kib'] / 1024:.0f} MiB")
    assert r["anon_growth_kib"] < 0.35 * size_kib, r
    assert r["anon_growth_kib"] < packed + 40 * 1024, r  # the packed copy + batches, nothing per sample × K
