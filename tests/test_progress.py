"""trajpool.progress: a tqdm bar on a terminal, a log line at most every interval (and a final one)
elsewhere, nothing at all when quiet; ``trajpool --quiet`` (before or after the sub-command) leaves only
results, warnings and errors."""

from __future__ import annotations

import logging
import sys

import pytest

import scenes
from trajpool import progress as P
from trajpool.cli import main


@pytest.fixture(autouse=True)
def not_quiet():
    P.set_quiet(False)
    yield
    P.set_quiet(False)


@pytest.fixture
def clock(monkeypatch):
    """A fake ``progress._clock``: set ``clock.t`` (s) to move time."""

    class Clock:
        t = 0.0

        def __call__(self) -> float:
            return self.t

    c = Clock()
    monkeypatch.setattr(P, "_clock", c)
    return c


def terminal(monkeypatch, is_tty: bool) -> None:
    monkeypatch.setattr(sys.stderr, "isatty", lambda: is_tty, raising=False)


def progress_lines(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == "trajpool.progress"]


def test_off_a_terminal_at_most_one_line_per_interval_and_a_final_line(monkeypatch, clock, caplog):
    terminal(monkeypatch, False)
    caplog.set_level(logging.INFO)
    p = P.Progress(100, "job", "item", interval=30)
    assert p.bar is None
    for t in (1, 10, 29, 32, 40, 50, 60, 64):  # due at 32 (32 s after the start) and at 64 (32 s after 32)
        clock.t = t
        p.update(10)
    clock.t = 80
    p.close()
    p.close()  # closing twice logs once
    lines = progress_lines(caplog)
    assert len(lines) == 3
    assert lines[0] == "job: 40/100 (40 %), 1.25 item/s, ETA 48 s"  # 40 done in 32 s: 60 left at 1.25 per s
    assert lines[1] == "job: 80/100 (80 %), 1.25 item/s, ETA 16 s"
    assert lines[2] == "job: done, 80/100 in 1 min 20 s, 1 item/s"


def test_log_line_with_unknown_total_and_postfix(monkeypatch, clock, caplog):
    terminal(monkeypatch, False)
    caplog.set_level(logging.INFO)
    with P.Progress(None, "prepare ds", "unit", interval=5) as p:
        clock.t = 6
        p.update(2, rows="1,200")
        clock.t = 8
    assert progress_lines(caplog) == ["prepare ds: 2, 0.333 unit/s, rows=1,200",
                                      "prepare ds: done, 2 in 8 s, 0.25 unit/s, rows=1,200"]


def test_an_error_inside_the_block_logs_no_final_line(monkeypatch, clock, caplog):
    terminal(monkeypatch, False)
    caplog.set_level(logging.INFO)
    with pytest.raises(RuntimeError), P.Progress(10, "job") as p:
        p.update(1)
        raise RuntimeError("boom")
    assert progress_lines(caplog) == []


def test_quiet_shows_nothing_on_a_terminal_or_off_it(monkeypatch, clock, caplog, capsys):
    caplog.set_level(logging.INFO)
    P.set_quiet(True)
    for is_tty in (True, False):
        terminal(monkeypatch, is_tty)
        with P.Progress(10, "job", interval=0) as p:
            assert p.bar is None and not p.enabled
            for _ in range(10):
                clock.t += 1
                p.update(1)
    assert caplog.records == []
    assert capsys.readouterr().err == ""


def test_a_terminal_gets_a_tqdm_bar_and_no_log_lines(monkeypatch, clock, caplog, capsys):
    from tqdm import tqdm

    terminal(monkeypatch, True)
    caplog.set_level(logging.INFO)
    handlers = list(logging.getLogger().handlers)
    with P.Progress(10, "bar job", "item", interval=0) as p:
        assert isinstance(p.bar, tqdm) and p.bar.leave is False
        for _ in range(10):
            clock.t += 1
            p.update(1, loss="0.5")
        assert p.bar.n == 10
    assert p.closed
    assert logging.getLogger().handlers == handlers  # console logging no longer through tqdm.write
    assert progress_lines(caplog) == []
    assert "bar job" in capsys.readouterr().err


def test_training_steps_log_every_n_steps_with_the_loop_text(monkeypatch, clock, caplog):
    terminal(monkeypatch, False)
    caplog.set_level(logging.INFO)
    logger = logging.getLogger("trajpool.train.loop")
    p = P.StepProgress(6, 0, "csp e1 mse", 2, True, logger)
    for pos in range(1, 7):
        p.step(pos, 1.5 / pos, 100.0 * pos)
    p.close()
    lines = [r.getMessage() for r in caplog.records if r.name == "trajpool.train.loop"]
    assert lines == ["csp e1 mse step 2/6 loss 0.75 200 samples/s", "csp e1 mse step 4/6 loss 0.375 400 samples/s",
                     "csp e1 mse step 6/6 loss 0.25 600 samples/s"]  # no final line: the epoch line follows
    quiet = P.StepProgress(6, 0, "x", 1, False, logger)  # a rank other than the main one
    quiet.step(1, 1.0, 1.0)
    assert len(caplog.records) == 3


@pytest.mark.parametrize("argv", [["--quiet", "prepare"], ["prepare", "-q"]])
def test_cli_quiet_prints_no_info_lines(tmp_path, caplog, capsys, argv):
    path = scenes.maneuver_scene().write(tmp_path / "trajectories-0750am-0805am.txt")
    caplog.set_level(logging.INFO)
    assert main(["prepare", str(path), "--out", str(tmp_path / "loud")]) == 0
    assert any(r.levelno == logging.INFO and r.name.startswith("trajpool") for r in caplog.records)
    assert not P.is_quiet()
    caplog.clear()
    capsys.readouterr()
    assert main([*argv, str(path), "--out", str(tmp_path / "ds")]) == 0
    assert P.is_quiet()
    assert [r for r in caplog.records if r.levelno < logging.WARNING] == []
    out = capsys.readouterr()
    assert "samples" in out.out  # the result still prints
    assert out.err == ""
    assert main(["--quiet", "inspect", str(tmp_path / "ds")]) == 0
    assert "merge" in capsys.readouterr().out
    assert [r for r in caplog.records if r.levelno < logging.WARNING] == []


def test_quiet_and_verbose_exclude_each_other(capsys):
    with pytest.raises(SystemExit):
        main(["--quiet", "--verbose", "models"])
    assert "not allowed" in capsys.readouterr().err


def test_duration_format():
    assert [P.duration(s) for s in (0, 42.4, 65, 3599, 3600 + 5 * 60 + 20)] == \
        ["0 s", "42 s", "1 min 05 s", "59 min 59 s", "1 h 05 min"]


def test_sumo_step_log_drives_the_progress(monkeypatch, tmp_path, caplog):
    """``sim.run.run_with_progress`` reads the ``Step #t`` lines (``\\r``-separated, split across reads)
    as simulated seconds; stderr and the return code come back."""
    from trajpool.sim.run import run_with_progress

    terminal(monkeypatch, False)
    monkeypatch.setattr(P, "LOG_INTERVAL_S", 0.0)
    caplog.set_level(logging.INFO)
    script = ("import sys\n"
              "for t in range(0, 41, 5):\n"
              "    sys.stdout.write(f'Step #{t}.00\\r'); sys.stdout.flush()\n"
              "sys.stdout.write('\\n'); sys.stderr.write('a warning'); sys.exit(3)\n")
    rc, err = run_with_progress([sys.executable, "-c", script], tmp_path, 40.0, "simulate fake")
    assert (rc, err) == (3, "a warning")
    lines = progress_lines(caplog)
    assert lines and all(line.startswith("simulate fake: ") for line in lines)
    assert not any("done" in line for line in lines)  # a failed run has no final line
    assert lines[-1].startswith("simulate fake: 40/40 (100 %)")


def test_evaluation_shows_progress_and_validation_does_not(small_dataset, monkeypatch, caplog):
    from trajpool.data.batch import BatchAssembler
    from trajpool.data.dataset import open_dataset
    from trajpool.evaluate.evaluate import accumulate, evaluate_model
    from trajpool.features import feature_config_for
    from trajpool.models import create_model

    terminal(monkeypatch, False)
    caplog.set_level(logging.INFO)
    ds, model = open_dataset(small_dataset), create_model("cv")
    res = evaluate_model(model, ds, split="test", bootstrap=0)
    n = res["subsets"]["overall"]["n"]
    (line,) = progress_lines(caplog)  # quicker than the interval: the final line only
    assert line.startswith(f"evaluating cv: done, {n}/{n} in ")
    caplog.clear()
    accumulate(model, BatchAssembler(ds, feature_config_for(model)), ds.split_indices("val"), batch_size=64)
    assert progress_lines(caplog) == []
