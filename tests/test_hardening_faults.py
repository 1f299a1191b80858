"""Fault injection in training: SIGKILL at random points, resume, and nothing is lost or corrupted.

A driver process (one Python start, trajpool imported once) forks real ``trajpool train`` runs
(the CLI's ``main``) and SIGKILLs them after seeded random delays, many times; after every kill
each checkpoint on disk must load (``load_checkpoint`` + ``model_from_state``), and the next attempt
continues with ``--resume`` (or starts afresh when no ``last.pt`` was written yet). The finished
run must equal an uninterrupted one: the same metrics.jsonl records (timings aside), the same
summary, bit-identical weights and optimizer state in ``last.pt`` and ``best.pt``.

Also: an unwritable output folder and a full disk are refused before any training step.
"""

from __future__ import annotations

import errno
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from trajpool.errors import TrajpoolError
from trajpool.runtime_checks import check_output_dir

KILLS = 14
TIMING_KEYS = {"samples_per_s", "epoch_train_s", "val_s", "train_samples_per_s", "train_s"}

DRIVER = textwrap.dedent('''
    import json, os, random, signal, sys, time
    from pathlib import Path
    import torch
    torch.set_num_threads(1)
    from trajpool.cli import main
    from trajpool.models.checkpoint import model_from_state
    from trajpool.train.checkpoint import load_checkpoint
    import trajpool.commands.train, trajpool.train.loop, trajpool.data.store, trajpool.data.batch  # noqa: F401
    import trajpool.models.losses, trajpool.evaluate.evaluate, trajpool.runtime_checks  # noqa: F401

    data, root, seed, kills = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    args = ["--model", "vlstm", "batch_size=16", "mse_epochs=2", "nll_epochs=1", "patience=0", "stride=2",
            "checkpoint_every=3", "log_every=1", "prefetch=false", "threads=1", "model_args.enc_dim=16",
            "model_args.dec_dim=16", "model_args.embed_dim=8", "model_args.dyn_dim=8"]

    def attempt(out, resume):
        argv = ["train", "--resume", str(out)] if resume else ["train", "--data", data, "--out", str(out)] + args
        pid = os.fork()
        if pid == 0:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1), os.dup2(devnull, 2)
            try:
                code = main(argv)
            except BaseException:
                code = 99
            os._exit(code)
        return pid

    def check_all(out):
        n = 0
        for ck in sorted(out.glob("*.pt")):
            state = load_checkpoint(ck)  # raises on a torn or unreadable file
            model_from_state(state["model"])
            n += 1
        return n

    ref = root / "reference"
    pid = attempt(ref, False)
    t0 = time.perf_counter()
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0, status
    t_ref = time.perf_counter() - t0

    rng = random.Random(seed)
    run = root / "killed"
    log = {"t_ref": t_ref, "kills": [], "checks": 0}
    def mtime(p):
        return p.stat().st_mtime_ns if p.exists() else None

    for k in range(kills):
        resume = (run / "last.pt").exists()
        before = mtime(run / "config.json")
        pid = attempt(run, resume)
        t0 = time.perf_counter()
        if rng.random() < 0.2:  # during start-up (reading the dataset, building the model, first files)
            delay = rng.uniform(0.0, 1.0)
        else:  # during training: once this attempt has written its config.json, a short random time on
            while mtime(run / "config.json") == before and time.perf_counter() - t0 < 30:
                time.sleep(0.01)
            delay = rng.uniform(0.0, 0.05 * t_ref)
        time.sleep(delay)
        delay = time.perf_counter() - t0  # since the fork
        os.kill(pid, signal.SIGKILL)
        _, status = os.waitpid(pid, 0)
        killed = os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL
        step = load_checkpoint(run / "last.pt")["step"] if (run / "last.pt").exists() else None
        log["kills"].append({"delay": delay, "resumed": resume, "killed": killed,
                             "exit": None if killed else os.waitstatus_to_exitcode(status), "last_step": step})
        log["checks"] += check_all(run)
    while True:  # let it finish (it may already have)
        resume = (run / "last.pt").exists()
        pid = attempt(run, resume)
        _, status = os.waitpid(pid, 0)
        code = os.waitstatus_to_exitcode(status)
        assert code == 0, code
        if json.loads((run / "summary.json").read_text()).get("finished"):
            break
    log["checks"] += check_all(run)
    log["stale_tmp"] = [p.name for p in run.iterdir() if p.name.endswith(".tmp")]
    print(json.dumps(log))
''')


def _records(path: Path) -> list[dict]:
    out = []
    for line in path.read_text().splitlines():
        r = json.loads(line)
        out.append({k: v for k, v in r.items() if k not in TIMING_KEYS})
    return out


def _assert_same_tensors(a, b, where: str = "") -> None:
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert set(a) == set(b), where
        for k in a:
            _assert_same_tensors(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same_tensors(x, y, f"{where}[{i}]")


def test_sigkill_at_random_points_then_resume_equals_an_uninterrupted_run(tmp_path: Path):
    from train_data import make_dataset

    from trajpool.train.checkpoint import load_checkpoint

    data = make_dataset(tmp_path / "data", per_lane=4, frames=200)
    proc = subprocess.run([sys.executable, "-c", DRIVER, str(data), str(tmp_path), "8", str(KILLS)],
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    log = json.loads(proc.stdout.strip().splitlines()[-1])
    kills = log["kills"]
    assert sum(k["killed"] for k in kills) >= KILLS - 2, kills  # really killed, not finished early
    assert sum(k["resumed"] for k in kills) >= 3, kills  # and resumed from a mid-run checkpoint many times
    assert log["checks"] > KILLS
    assert log["stale_tmp"] == []  # a resume removes temp files of interrupted checkpoint writes
    ref, run = tmp_path / "reference", tmp_path / "killed"
    assert _records(run / "metrics.jsonl") == _records(ref / "metrics.jsonl")
    s_ref, s_run = (json.loads((d / "summary.json").read_text()) for d in (ref, run))
    for key in ("finished", "stop_reason", "epochs", "steps", "best_epoch", "best_val_loss"):
        assert s_run[key] == s_ref[key], key
    for name in ("last.pt", "best.pt"):
        a, b = load_checkpoint(ref / name), load_checkpoint(run / name)
        _assert_same_tensors(a["model"]["state_dict"], b["model"]["state_dict"], name)
        _assert_same_tensors(a["optimizer"]["state"], b["optimizer"]["state"], name + " optimizer")
        assert a["step"] == b["step"] and a["epoch"] == b["epoch"]
    print(f"\n[hardening faults] {len(kills)} SIGKILLs ({sum(k['resumed'] for k in kills)} after a resume), "
          f"{log['checks']} checkpoint loads, all readable; last.pt steps after each kill "
          f"{[k['last_step'] for k in kills]}; reference run {log['t_ref']:.1f} s; "
          f"stale temp files {len(log['stale_tmp'])}")


# ---- unwritable output folder, full disk: refused before any work ------------------------------------------

def _train_cfg(data: Path, out: Path):
    from trajpool.train.config import TrainConfig

    return TrainConfig(data=str(data), model="vlstm", out=str(out), batch_size=8, mse_epochs=1, nll_epochs=0,
                       max_steps=2, prefetch=False, threads=1,
                       model_args={"enc_dim": 16, "dec_dim": 16, "embed_dim": 8, "dyn_dim": 8})


@pytest.fixture(scope="module")
def small_data(tmp_path_factory) -> Path:
    from train_data import make_dataset

    return make_dataset(tmp_path_factory.mktemp("d") / "ds", per_lane=2, frames=120)


def _no_step_taken(monkeypatch):
    from trajpool.train import loop

    def fail(*a, **k):
        raise AssertionError("a training step ran before the output check")

    monkeypatch.setattr(loop, "phase_loss", fail)


def test_output_folder_under_a_file_is_refused_before_training(tmp_path: Path, small_data: Path, monkeypatch):
    from trajpool.train import train

    blocker = tmp_path / "not_a_folder"
    blocker.write_text("x")
    _no_step_taken(monkeypatch)
    with pytest.raises(TrajpoolError, match="cannot write to the output folder"):
        train(_train_cfg(small_data, blocker / "run"))


@pytest.mark.skipif(hasattr(__import__("os"), "geteuid") and __import__("os").geteuid() == 0,
                    reason="root ignores folder permissions")
def test_read_only_output_folder_is_refused_before_training(tmp_path: Path, small_data: Path, monkeypatch):
    from trajpool.train import train

    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    _no_step_taken(monkeypatch)
    try:
        with pytest.raises(TrajpoolError, match="permission denied"):
            train(_train_cfg(small_data, ro / "run"))
    finally:
        ro.chmod(0o700)


def test_read_only_file_system_is_named(tmp_path: Path, monkeypatch):
    """What a read-only mount looks like (EROFS from the probe write), also when run as root."""
    import tempfile

    def erofs(*a, **k):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(tempfile, "mkstemp", erofs)
    with pytest.raises(TrajpoolError, match="read-only file system"):
        check_output_dir(tmp_path / "run")


def test_full_disk_is_refused_before_training_by_the_cli(tmp_path: Path, small_data: Path, monkeypatch, capsys):
    from trajpool import runtime_checks
    from trajpool.cli import main

    monkeypatch.setattr(runtime_checks, "free_bytes", lambda path: 3 * 2**20)  # 3 MiB left
    _no_step_taken(monkeypatch)
    code = main(["train", "--data", str(small_data), "--model", "vlstm", "--out", str(tmp_path / "run"),
                 "batch_size=8", "max_steps=2", "model_args.enc_dim=16"])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 2 and "MiB free" in err and "nothing was started" in err, err
    assert not (tmp_path / "run" / "last.pt").exists()


def test_free_space_check_is_against_the_checkpoint_size(tmp_path: Path, monkeypatch):
    from trajpool import runtime_checks
    from trajpool.models import create_model

    need = runtime_checks.checkpoint_bytes(create_model("polar_vr"))
    n_params = sum(p.numel() for p in create_model("polar_vr").parameters())
    assert 3 * 4 * n_params < need < 3 * 4 * n_params + 2 * 2**20  # weights + 2 Adam moments (+ buffers, slack)
    monkeypatch.setattr(runtime_checks, "free_bytes", lambda path: 10 * need)
    check_output_dir(tmp_path / "a", need)  # plenty
    monkeypatch.setattr(runtime_checks, "free_bytes", lambda path: int(1.5 * need))
    if 2 * need > runtime_checks.MIN_FREE_BYTES:
        with pytest.raises(TrajpoolError, match="MiB free"):
            check_output_dir(tmp_path / "b", need)
    with pytest.raises(TrajpoolError, match="MiB free"):
        check_output_dir(tmp_path / "c", 10**12)  # a terabyte of checkpoints


def test_prepare_refuses_an_unwritable_or_full_output_before_reading(tmp_path: Path, monkeypatch):
    from trajpool import runtime_checks
    from trajpool.data import readers, store

    raw = tmp_path / "us101-0750-0805.txt"
    raw.write_bytes(b"1 1 1 0 6 100 0 0 15 6 2 40 0 1 0 0 0 0\n" * 10)
    assert runtime_checks.estimated_dataset_bytes([raw]) == 2 * raw.stat().st_size

    def never(*a, **k):
        raise AssertionError("the input was read before the output check")

    monkeypatch.setattr(readers, "read_tracks", never)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(TrajpoolError, match="not a folder"):
        store.prepare([raw], blocker / "ds")
    monkeypatch.setattr(runtime_checks, "free_bytes", lambda path: 2**20)
    with pytest.raises(TrajpoolError, match="MiB free"):
        store.prepare([raw], tmp_path / "ds")
