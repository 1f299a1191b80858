"""Training loop: resume == uninterrupted, same seed → same metrics, checkpoints, configs, CLI."""

from __future__ import annotations

import json
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from train_data import make_dataset
from trajpool.cli import main as cli_main
from trajpool.errors import TrajpoolError
from trajpool.models.config import ModelConfig
from trajpool.train import TrainConfig, load_train_config, train
from trajpool.train.config import split_epochs

REPO = Path(__file__).resolve().parents[1]
TINY = {"embed_dim": 8, "enc_dim": 16, "dyn_dim": 8, "dec_dim": 16}


def tiny(dataset: Path, out: Path, **kw) -> TrainConfig:
    base = TrainConfig(data=str(dataset), model="vlstm", model_args=ModelConfig(maneuvers=True, **TINY), out=str(out),
                       batch_size=64, stride=3, val_stride=6, mse_epochs=1, nll_epochs=1, norm_samples=256,
                       threads=1, log_every=10, eval_batch_size=2048, prefetch=True)
    return replace(base, **kw)


def records(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def epochs(run: Path, partial: bool = False) -> list[dict]:
    """The run's epoch records: the full epochs, or (``partial``) the validations of early stops."""
    return [r for r in records(run) if r["event"] == "epoch" and r["partial"] == partial]


def weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, weights_only=True)["model"]["state_dict"]


def strip_times(rec: dict) -> dict:
    return {k: v for k, v in rec.items() if not k.endswith("_s") and k != "best"}


def test_resume_after_interruption_equals_uninterrupted(dataset: Path, tmp_path: Path) -> None:
    full = train(tiny(dataset, tmp_path / "full"))
    part = train(tiny(dataset, tmp_path / "part", max_steps=17))  # stops inside epoch 1
    state = torch.load(part / "last.pt", weights_only=True)
    assert state["step"] == 17 and state["epoch"] == 0 and state["epoch_pos"] == 17 and not state["done"]
    assert epochs(part) == [] and [r["step"] for r in epochs(part, partial=True)] == [17]  # validated at the stop
    # resume (through the CLI) with no step limit: it must finish exactly like the uninterrupted run
    assert cli_main(["train", "--resume", str(part)]) == 0
    a, b = epochs(full), epochs(part)
    assert [strip_times(r) for r in a] == [strip_times(r) for r in b]
    assert len(a) == 2 and [r["phase"] for r in a] == ["mse", "nll"]
    assert [r["event"] for r in records(part) if r["event"] != "step"] == ["epoch"] * 3  # the stop line was redone
    for name in ("last.pt", "best.pt"):  # best.pt: the NLL epoch's in both
        for k, v in weights(full / name).items():
            assert torch.equal(v, weights(part / name)[k]), (name, k)
    summary = json.loads((part / "summary.json").read_text())
    assert summary["finished"] and summary["stop_reason"] == "epochs"


def test_same_seed_same_metrics_other_seed_differs(dataset: Path, tmp_path: Path) -> None:
    cfg = tiny(dataset, tmp_path / "a", mse_epochs=1, nll_epochs=0, max_steps=None)
    a = epochs(train(cfg))
    b = epochs(train(replace(cfg, out=str(tmp_path / "b"))))
    c = epochs(train(replace(cfg, out=str(tmp_path / "c"), seed=1)))
    assert [strip_times(r) for r in a] == [strip_times(r) for r in b]
    assert a[0]["val_loss"] != c[0]["val_loss"]


def test_a_busy_machine_does_not_change_a_run(dataset: Path, tmp_path: Path) -> None:
    """Default threads, maneuver heads, both phases: the same run trained again while another process keeps
    a core busy has bit-identical weights (its thread count is fixed when it starts and recorded, not
    lowered to the cores the load leaves free: on 2 cores 1 and 2 threads round the NLL phase's
    gradients differently)."""
    import subprocess
    import sys

    cfg = tiny(dataset, tmp_path / "quiet", model="csp", threads=None)
    quiet = train(cfg)
    burner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        busy = train(replace(cfg, out=str(tmp_path / "busy")))
    finally:
        burner.kill()
        burner.wait()
    for name in ("last.pt", "best.pt"):
        assert torch.load(busy / name, weights_only=True)["threads"] == \
            torch.load(quiet / name, weights_only=True)["threads"]
        for k, v in weights(quiet / name).items():
            assert torch.equal(v, weights(busy / name)[k]), (name, k)
    assert [strip_times(r) for r in epochs(busy)] == [strip_times(r) for r in epochs(quiet)]


def test_checkpoint_contents_are_weights_only(dataset: Path, tmp_path: Path) -> None:
    run = train(tiny(dataset, tmp_path / "run", mse_epochs=1, nll_epochs=0))
    for name in ("best.pt", "last.pt"):
        ck = torch.load(run / name, weights_only=True)
        for key in ("model", "optimizer", "scheduler", "epoch", "step", "epoch_pos", "best_metric", "config",
                    "feature_config", "rng"):
            assert key in ck, key
        assert set(ck["rng"]) >= {"torch", "numpy", "python"}
        assert ck["config"]["model"] == "vlstm" and ck["feature_config"]["representation"] == "cartesian"
        norm = ck["model"]["normalization"]
        assert not torch.equal(norm["std"], torch.ones_like(norm["std"]))  # statistics were computed
    saved = json.loads((run / "config.json").read_text())
    assert saved["train"]["stride"] == 3
    assert tomllib.loads((run / "config.toml").read_text())["model"] == "vlstm"
    # a second fresh run into the same folder is refused
    with pytest.raises(TrajpoolError, match="--resume"):
        train(tiny(dataset, tmp_path / "run"))


def test_learning_beats_constant_velocity_on_training_data(tmp_path: Path) -> None:
    """A few hundred steps on a small dataset whose speeds oscillate (constant velocity cannot follow)."""
    from trajpool.data.dataset import open_dataset
    from trajpool.evaluate import evaluate_model
    from trajpool.models import create_model
    from trajpool.models.checkpoint import load_model

    data = make_dataset(tmp_path / "ds", amp=(3.0, 5.0))
    cfg = TrainConfig(data=str(data), model="vlstm", out=str(tmp_path / "run"),
                      model_args=ModelConfig(maneuvers=False, dec_dim=64), batch_size=32, stride=1, val_stride=10,
                      mse_epochs=3, nll_epochs=0, max_steps=300, threads=1, norm_samples=1024, eval_batch_size=2048)
    run = train(cfg)
    ds = open_dataset(data)
    learned = evaluate_model(load_model(run / "last.pt"), ds, split="train", stride=2)["subsets"]["overall"]
    cv = evaluate_model(create_model("cv"), ds, split="train", stride=2)["subsets"]["overall"]
    assert learned["n"] == cv["n"] > 1000
    assert learned["ade"] < cv["ade"]
    assert learned["rmse"][4] < cv["rmse"][4] and learned["rmse"][2] < cv["rmse"][2]


def test_split_epochs_keeps_ratio_with_one_nll_epoch() -> None:
    assert [split_epochs(n) for n in (1, 2, 3, 4, 8, 16)] == [(0, 1), (1, 1), (2, 1), (2, 2), (5, 3), (10, 6)]
    with pytest.raises(ValueError):
        split_epochs(0)


def test_the_paper_recipe_keeps_the_reference_settings() -> None:
    from trajpool.recipes import find_recipe

    paper = find_recipe("paper")
    for name in paper.variants():  # configs/paper/<variant>.toml read alone, as --config reads it
        cfg = load_train_config(str(REPO / "configs" / "paper" / f"{name}.toml"))
        assert cfg == paper.config(name)
        recipe = TrainConfig()
        assert (cfg.lr, cfg.batch_size, cfg.grad_clip, cfg.mse_epochs, cfg.nll_epochs) == \
               (recipe.lr, recipe.batch_size, recipe.grad_clip, 5, 3)


def test_config_errors_are_clear(dataset: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown config key"):
        load_train_config(None, ["learning_rate=1"])
    with pytest.raises(ValueError, match="batch_size"):
        load_train_config(None, ["batch_size=0"])
    rc = cli_main(["train", "--data", str(dataset), "--model", "cv", "--out", str(tmp_path / "cv")])
    assert rc == 2  # cv has nothing to train: one-line error, exit code 2
    rc = cli_main(["train", "--data", str(dataset), "--model", "vlstm", "--out", str(tmp_path / "x"), "lr=-1"])
    assert rc == 2


def test_cli_train_epochs_and_overrides(dataset: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "cli"
    config = REPO / "configs" / "paper" / "sgan_nomaneuver.toml"
    rc = cli_main(["train", "--data", str(dataset), "--config", str(config),
                   "--out", str(out), "--epochs", "1", "--stride", "6", "batch_size=64", "threads=1",
                   "val_stride=12", "model_args.enc_dim=16", "model_args.dec_dim=16"])
    assert rc == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["train"]["model"] == "sgan" and cfg["train"]["model_args"]["maneuvers"] is False
    assert (cfg["train"]["mse_epochs"], cfg["train"]["nll_epochs"]) == (0, 1)
    assert cfg["model"]["enc_dim"] == 16
    rec = epochs(out)
    assert len(rec) == 1 and rec[0]["phase"] == "nll" and all(np.isfinite(rec[0]["val_rmse"]))


def test_end_of_epoch_phases_patience_and_best() -> None:
    from trajpool.train.state import LoopState, end_of_epoch

    cfg = TrainConfig(mse_epochs=3, nll_epochs=2, patience=1)
    s = LoopState(epoch_pos=7)
    assert end_of_epoch(s, 5.0, cfg) is True and s.phase == "mse" and s.epoch_pos == 0
    assert end_of_epoch(s, 6.0, cfg) is False  # no better: patience 1 exhausted → NLL phase
    assert (s.phase, s.phase_epoch, s.best_metric, s.epoch) == ("nll", 0, float("inf"), 2)
    assert end_of_epoch(s, 9.0, cfg) is True and s.best_epoch == 3  # first NLL epoch is the new best
    assert end_of_epoch(s, 8.0, cfg) is True and s.done and s.stop_reason == "epochs"
    s2 = replace(s, phase="nll", phase_epoch=0, best_metric=1.0, bad_epochs=0, done=False)
    assert end_of_epoch(s2, float("nan"), cfg) is False and s2.done and s2.stop_reason == "patience"
    # without patience the MSE phase runs all its epochs
    s3 = replace(s, phase="mse", phase_epoch=0, best_metric=1.0, bad_epochs=0, done=False)
    for _ in range(3):
        end_of_epoch(s3, 2.0, replace(cfg, patience=0))
    assert s3.phase == "nll" and not s3.done


def test_default_threads_are_the_process_share_of_the_cores(monkeypatch):
    import torch

    from trajpool.train import loop

    cpu = torch.device("cpu")
    for cores, procs, want in ((2, 1, 2), (1, 1, 1), (8, 1, 8), (8, 2, 4), (4, 4, 1), (2, 4, 1)):
        monkeypatch.setattr(loop, "available_cpus", lambda c=cores: c)
        assert loop.default_threads(cpu, procs) == want, (cores, procs)
    assert loop.default_threads(torch.device("cuda"), 1) == torch.get_num_threads()


def steps_per_epoch(dataset: Path, tmp_path: Path) -> int:
    run = train(tiny(dataset, tmp_path / "probe", mse_epochs=1, nll_epochs=0, max_steps=1))
    return json.loads((run / "summary.json").read_text())["steps_per_epoch"]


def test_max_steps_inside_the_nll_epoch_validates_and_keeps_the_nll_model(dataset: Path, tmp_path: Path) -> None:
    """The scenario at toy size: --max-steps ends the run inside its NLL epoch. best.pt must be
    the model where it stopped (an NLL checkpoint always replaces the MSE phase's), validated there."""
    spe = steps_per_epoch(dataset, tmp_path)
    stop = spe + spe // 2
    run = train(tiny(dataset, tmp_path / "run", max_steps=stop))
    best = torch.load(run / "best.pt", weights_only=True)
    assert best["phase"] == "nll" and best["step"] == stop and best["best"]["partial"]
    for k, v in weights(run / "last.pt").items():
        assert torch.equal(v, best["model"]["state_dict"][k]), k
    (full,), (part,) = epochs(run), epochs(run, partial=True)
    assert full["phase"] == "mse" and full["best"]  # epoch 1's best.pt, replaced by ...
    assert (part["phase"], part["epoch"], part["step"], part["epoch_pos"], part["best"]) == \
        ("nll", 2, stop, spe // 2, True)
    assert np.isfinite(part["val_loss"]) and part["val_n"] > 0 and all(np.isfinite(part["val_rmse"]))
    summary = json.loads((run / "summary.json").read_text())
    assert summary["stop_reason"] == "max_steps" and not summary["finished"]
    assert summary["phases_run"] == ["mse", "nll"] and summary["nll_phase_ran"] is True
    assert summary["best_checkpoint"] == {"phase": "nll", "epoch": 2, "step": stop, "partial": True,
                                          "val_loss": part["val_loss"]}
    assert summary["best_epoch"] == 2 and summary["best_val_loss"] == part["val_loss"]
    # a larger budget resumes where it stopped and ends with the NLL epoch's end as best.pt
    train(tiny(dataset, tmp_path / "run", max_steps=None), resume=run)
    after = json.loads((run / "summary.json").read_text())
    assert after["finished"] and after["steps"] == 2 * spe and after["best_checkpoint"]["phase"] == "nll"


def test_a_run_stopped_in_the_mse_phase_says_its_nll_phase_never_ran(dataset: Path, tmp_path: Path) -> None:
    spe = steps_per_epoch(dataset, tmp_path)
    for name, stop in (("inside", spe // 2), ("at_the_end", spe)):  # at the end: handed over, no NLL step
        run = train(tiny(dataset, tmp_path / name, max_steps=stop))
        summary = json.loads((run / "summary.json").read_text())
        assert summary["phases_run"] == ["mse"] and summary["nll_phase_ran"] is False, name
        assert summary["stop_reason"] == "max_steps" and summary["best_checkpoint"]["phase"] == "mse"
        best = torch.load(run / "best.pt", weights_only=True)
        assert best["phase"] == "mse" and best["step"] == stop, name  # the phase the model was trained in
        assert torch.load(run / "last.pt", weights_only=True)["phase"] == ("mse" if stop < spe else "nll")
        assert len(epochs(run, partial=True)) == (1 if stop < spe else 0)


def test_take_best_chooses_within_the_final_phase() -> None:
    from trajpool.train.state import LoopState, take_best

    s = LoopState()
    seq = [("mse", 5.0, False, True), ("mse", 6.0, False, False), ("mse", 4.0, True, True),
           ("nll", 9.0, False, True),  # a worse number, but the first NLL checkpoint: always taken
           ("nll", float("nan"), False, False), ("nll", 8.5, True, True), ("nll", 8.5, False, False)]
    for step, (phase, loss, partial, want) in enumerate(seq, 1):
        s.step = step
        assert take_best(s, phase, loss, step, partial) is want, (step, phase, loss)
    assert s.best == {"phase": "nll", "epoch": 6, "step": 6, "partial": True, "val_loss": 8.5}
    s = LoopState(step=3)
    assert take_best(s, "nll", float("nan"), 1, False) and s.best["val_loss"] == float("inf")
    assert take_best(s, "nll", 1e9, 2, False)  # any finite loss beats a non-finite one


def test_a_checkpoint_from_before_best_was_recorded_resumes_with_its_phase_best() -> None:
    from trajpool.train.state import NO_BEST, _resumed_best

    assert _resumed_best({"phase": "nll", "best_epoch": 6, "best_metric": 2.5}) == \
        {"phase": "nll", "epoch": 6, "step": None, "partial": False, "val_loss": 2.5}
    assert _resumed_best({"phase": "nll", "best_epoch": 5, "best_metric": float("inf")}) == NO_BEST  # handed over


def test_loop_state_keeps_the_checkpoint_keys_and_reads_older_checkpoints() -> None:
    from trajpool.train.state import LoopState

    keys = ["epoch", "step", "epoch_pos", "phase", "phase_epoch", "best_metric", "best_epoch", "bad_epochs", "done",
            "stop_reason", "epoch_loss_sum", "epoch_loss_n", "train_s", "samples_seen", "best"]
    s = LoopState(epoch=2, step=50, phase="nll", best_metric=2.5, best_epoch=2)
    assert list(s.to_checkpoint()) == keys  # the order every last.pt / best.pt was written with
    cfg = TrainConfig(mse_epochs=0, nll_epochs=2)
    assert LoopState.from_checkpoint({**s.to_checkpoint(), "model": {}}, cfg) == s
    old = {k: v for k, v in s.to_checkpoint().items() if k not in ("best", "train_s", "samples_seen")}
    back = LoopState.from_checkpoint(old, cfg)  # written before these were recorded
    assert (back.train_s, back.samples_seen, back.step) == (0.0, 0, 50)
    assert back.best == {"phase": "nll", "epoch": 2, "step": None, "partial": False, "val_loss": 2.5}


def test_phases_run_from_the_loop_position() -> None:
    from trajpool.train.state import LoopState, phases_run


    def at(step, phase, phase_epoch, pos):
        return LoopState(step=step, phase=phase, phase_epoch=phase_epoch, epoch_pos=pos)

    assert phases_run(at(0, "mse", 0, 0), 10) == []
    assert phases_run(at(25, "mse", 2, 5), 10) == ["mse"]
    assert phases_run(at(30, "nll", 0, 0), 10) == ["mse"]  # handed over, no NLL step yet
    assert phases_run(at(33, "nll", 0, 3), 10) == ["mse", "nll"]
    assert phases_run(at(50, "nll", 2, 0), 10) == ["mse", "nll"]
    assert phases_run(at(20, "nll", 2, 0), 10) == ["nll"]  # an NLL-only recipe


def test_runs_record_code_and_dataset_versions(dataset: Path, tmp_path: Path) -> None:
    from trajpool.data.dataset import open_dataset
    from trajpool.versions import CODE_VERSIONS

    data_versions = open_dataset(dataset).meta.get("versions")
    assert data_versions  # a dataset written now records them
    run = train(tiny(dataset, tmp_path / "run", mse_epochs=1, nll_epochs=0))
    for obj in (json.loads((run / "config.json").read_text()), json.loads((run / "summary.json").read_text()),
                torch.load(run / "best.pt", weights_only=True), torch.load(run / "last.pt", weights_only=True)):
        assert obj["versions"] == CODE_VERSIONS and obj["dataset_versions"] == data_versions
    summary = json.loads((run / "summary.json").read_text())
    assert summary["phases_run"] == ["mse"] and summary["nll_phase_ran"] is False and summary["finished"]


# ---- faults: SIGKILL at random points, then resume (the driver forks real `trajpool train` runs) ----------

KILLS = 14
TIMING_KEYS = {"samples_per_s", "epoch_train_s", "val_s", "train_samples_per_s", "train_s"}

KILL_DRIVER = '''
import json, os, random, signal, sys, time
from pathlib import Path
import torch
torch.set_num_threads(1)
from trajpool.cli import main
from trajpool.models.checkpoint import model_from_state
from trajpool.train.checkpoint import load_checkpoint
import trajpool.commands.train, trajpool.train.loop, trajpool.data.dataset, trajpool.data.batch  # noqa: F401
import trajpool.models.losses, trajpool.evaluate.evaluate, trajpool.runtime_checks  # noqa: F401

data, root, seed, kills = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
# the default threads (the machine's cores, fixed for the run), maneuver heads, both phases
args = ["--model", "vlstm", "batch_size=16", "mse_epochs=1", "nll_epochs=1", "patience=0", "stride=2",
        "checkpoint_every=3", "log_every=1", "prefetch=false", "maneuvers=true", "model_args.enc_dim=16",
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
    if k >= kills - 4:  # the last kills in the NLL phase, just after one of this attempt's checkpoints
        start_step = load_checkpoint(run / "last.pt")["step"] if resume else -1
        while time.perf_counter() - t0 < 60:
            try:
                last = load_checkpoint(run / "last.pt")
            except Exception:  # not there yet, or being replaced
                last = {}
            if last.get("phase") == "nll" and last.get("step", -1) > start_step:
                break
            time.sleep(0.005)
        delay = rng.uniform(0.0, 0.02 * t_ref)
    elif rng.random() < 0.2:  # during start-up (reading the dataset, building the model, first files)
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
    last = load_checkpoint(run / "last.pt") if (run / "last.pt").exists() else {}
    log["kills"].append({"delay": delay, "resumed": resume, "killed": killed,
                         "exit": None if killed else os.waitstatus_to_exitcode(status), "last_step": last.get("step"),
                         "phase": last.get("phase"), "threads": last.get("threads")})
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
'''


def _untimed_records(path: Path) -> list[dict]:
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
    """A driver process (one Python start, trajpool imported once) forks real ``trajpool train`` runs
    (the default settings, a model with maneuver heads)
    (the CLI's ``main``) and SIGKILLs them after seeded random delays, many times; after every kill
    each checkpoint on disk must load (``load_checkpoint`` + ``model_from_state``), and the next attempt
    continues with ``--resume`` (or starts afresh when no ``last.pt`` was written yet). The finished
    run must equal an uninterrupted one: the same metrics.jsonl records (timings aside), the same
    summary, bit-identical weights and optimizer state in ``last.pt`` and ``best.pt``."""
    import subprocess
    import sys

    from trajpool.runtime import available_cpus
    from trajpool.train.checkpoint import load_checkpoint

    data = make_dataset(tmp_path / "data", per_lane=4, frames=200)
    proc = subprocess.run([sys.executable, "-c", KILL_DRIVER, str(data), str(tmp_path), "8", str(KILLS)],
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    log = json.loads(proc.stdout.strip().splitlines()[-1])
    kills = log["kills"]
    assert sum(k["killed"] for k in kills) >= KILLS - 2, kills  # really killed, not finished early
    assert sum(k["resumed"] for k in kills) >= 3, kills  # and resumed from a mid-run checkpoint many times
    assert sum(k["killed"] and k["phase"] == "nll" for k in kills) >= 2, kills  # the NLL phase killed too
    assert {k["threads"] for k in kills if k["threads"]} == {available_cpus()}  # the default, recorded
    assert log["checks"] > KILLS
    assert log["stale_tmp"] == []  # a resume removes temp files of interrupted checkpoint writes
    ref, run = tmp_path / "reference", tmp_path / "killed"
    assert _untimed_records(run / "metrics.jsonl") == _untimed_records(ref / "metrics.jsonl")
    s_ref, s_run = (json.loads((d / "summary.json").read_text()) for d in (ref, run))
    for key in ("finished", "stop_reason", "epochs", "steps", "best_epoch", "best_val_loss"):
        assert s_run[key] == s_ref[key], key
    for name in ("last.pt", "best.pt"):
        a, b = load_checkpoint(ref / name), load_checkpoint(run / name)
        _assert_same_tensors(a["model"]["state_dict"], b["model"]["state_dict"], name)
        _assert_same_tensors(a["optimizer"]["state"], b["optimizer"]["state"], name + " optimizer")
        assert a["step"] == b["step"] and a["epoch"] == b["epoch"]
    print(f"\n[faults] {len(kills)} SIGKILLs ({sum(k['resumed'] for k in kills)} after a resume), "
          f"{log['checks']} checkpoint loads, all readable; last.pt steps after each kill "
          f"{[k['last_step'] for k in kills]}; reference run {log['t_ref']:.1f} s; "
          f"stale temp files {len(log['stale_tmp'])}")


# ---- an unwritable output folder or a full disk: refused before any training step --------------------------

def _train_cfg(data: Path, out: Path):
    return TrainConfig(data=str(data), model="vlstm", out=str(out), batch_size=8, mse_epochs=1, nll_epochs=0,
                       max_steps=2, prefetch=False, threads=1, model_args=ModelConfig(**TINY))


def _no_step_taken(monkeypatch):
    from trajpool.train import loop

    def fail(*a, **k):
        raise AssertionError("a training step ran before the output check")

    monkeypatch.setattr(loop, "phase_loss", fail)


def test_output_folder_under_a_file_is_refused_before_training(tmp_path: Path, small_dataset: Path, monkeypatch):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("x")
    _no_step_taken(monkeypatch)
    with pytest.raises(TrajpoolError, match="cannot write to the output folder"):
        train(_train_cfg(small_dataset, blocker / "run"))


@pytest.mark.skipif(hasattr(__import__("os"), "geteuid") and __import__("os").geteuid() == 0,
                    reason="root ignores folder permissions")
def test_read_only_output_folder_is_refused_before_training(tmp_path: Path, small_dataset: Path, monkeypatch):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    _no_step_taken(monkeypatch)
    try:
        with pytest.raises(TrajpoolError, match="permission denied"):
            train(_train_cfg(small_dataset, ro / "run"))
    finally:
        ro.chmod(0o700)


def test_full_disk_is_refused_before_training_by_the_cli(tmp_path: Path, small_dataset: Path, monkeypatch, capsys):
    from trajpool import runtime_checks

    monkeypatch.setattr(runtime_checks, "free_bytes", lambda path: 3 * 2**20)  # 3 MiB left
    _no_step_taken(monkeypatch)
    code = cli_main(["train", "--data", str(small_dataset), "--model", "vlstm", "--out", str(tmp_path / "run"),
                     "batch_size=8", "max_steps=2", "model_args.enc_dim=16"])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 2 and "MiB free" in err and "nothing was started" in err, err
    assert not (tmp_path / "run" / "last.pt").exists()


# ---- a NaN loss stops training, naming the batch, without writing a NaN checkpoint -----------------------

def test_nan_loss_stops_training_naming_the_batch(tmp_path: Path, monkeypatch):
    from trajpool.train import loop

    data = make_dataset(tmp_path / "data", per_lane=3, frames=200)
    real = loop.phase_loss
    calls = {"n": 0, "index": None}

    def poisoned(model, batch, phase, *options):
        calls["n"] += 1
        loss = real(model, batch, phase, *options)
        if calls["n"] == 3:  # the third training step: a NaN, as from a corrupt sample
            calls["index"] = batch.index.tolist()
            return loss * float("nan")
        return loss

    monkeypatch.setattr(loop, "phase_loss", poisoned)
    cfg = TrainConfig(data=str(data), model="vlstm", out=str(tmp_path / "run"), batch_size=8, mse_epochs=1,
                      nll_epochs=0, max_steps=20, log_every=1, prefetch=False, threads=1,
                      model_args=ModelConfig(enc_dim=16, dec_dim=16))
    with pytest.raises(TrajpoolError) as info:
        loop.train(cfg)
    msg = str(info.value)
    assert "step 3" in msg and "nan" in msg.lower()
    assert str(calls["index"][0]) in msg, msg  # the sample indices of the batch are named
    for ck in (tmp_path / "run").glob("*.pt"):
        from trajpool.train.checkpoint import load_checkpoint

        state = load_checkpoint(ck)["model"]["state_dict"]
        assert all(torch.isfinite(v).all() for v in state.values() if v.is_floating_point()), ck
