"""Progress of the long stages (simulate, prepare, evaluate, benchmark, report, training): the one home.

``Progress(total, desc, unit)`` shows, on an interactive stderr, a tqdm bar with the rate and the ETA
(``leave=False``: it disappears when done, the stage's own result line stays); anywhere else (a log
file, a pipe, CI) an INFO log line at most every ``interval`` seconds (``LOG_INTERVAL_S``) with
done/total, the rate and the ETA, and one final line. ``set_quiet(True)`` (``trajpool --quiet``)
silences both. ``StepProgress`` is training's variant: loss and samples/s on the bar, and off a
terminal its line every ``log_every`` steps instead of by time.

    with Progress(len(indices), f"evaluating {name}", "sample") as bar:
        for chunk in chunks:
            ...
            bar.update(len(chunk))
"""

from __future__ import annotations

import logging
import math
import sys
import time
from typing import Any

log = logging.getLogger(__name__)

LOG_INTERVAL_S = 30.0  # s between two log lines off a terminal
_clock = time.monotonic  # a module attribute, so tests can replace it
_quiet = False
_bars_open = 0  # bars drawn now; while any is, console log lines go through tqdm.write
_redirect: Any = None


def set_quiet(quiet: bool = True) -> None:
    """Silence (or restore) every progress bar and progress log line from now on (``trajpool --quiet``)."""
    global _quiet
    _quiet = bool(quiet)


def is_quiet() -> bool:
    return _quiet


def on_terminal() -> bool:
    """Whether stderr is an interactive terminal (where a bar is drawn)."""
    try:
        return sys.stderr is not None and sys.stderr.isatty()
    except (AttributeError, ValueError):  # replaced by an object without isatty, or closed
        return False


def _bar_opened() -> None:
    """Console logging through ``tqdm.write`` while a bar is drawn, so that a log line does not land in
    the middle of a bar (``tqdm.contrib.logging``)."""
    global _bars_open, _redirect
    _bars_open += 1
    if _bars_open == 1:
        try:
            # tqdm here, not at import: the cli imports this module, and trajpool --help stays fast
            from tqdm.contrib.logging import logging_redirect_tqdm
        except ImportError:  # pragma: no cover - tqdm before 4.60
            return
        _redirect = logging_redirect_tqdm()
        _redirect.__enter__()


def _bar_closed() -> None:
    global _bars_open, _redirect
    _bars_open = max(_bars_open - 1, 0)
    if _bars_open == 0 and _redirect is not None:
        redirect, _redirect = _redirect, None
        redirect.__exit__(None, None, None)


def duration(seconds: float) -> str:
    """``42 s``, ``6 min 05 s``, ``1 h 05 min``."""
    s = max(int(round(seconds)), 0)
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


def _count(x: float) -> str:
    return f"{x:.0f}" if float(x).is_integer() else f"{x:.1f}"


def _rate(r: float) -> str:
    return f"{r:.3g}" if r < 100 else f"{r:.0f}"


class Progress:
    """Progress over ``total`` ``unit``s (None: unknown, no ETA), named ``desc``; see the module doc.

    ``interval``: seconds between log lines (default ``LOG_INTERVAL_S``). ``update(n, **postfix)`` adds
    ``n`` done, ``advance_to(pos, **postfix)`` sets the position (both show ``postfix`` on the bar and in
    the log line); ``close()`` (or leaving the ``with`` block without an error) removes the bar, or logs
    the final line. ``enabled=False`` (or quiet) shows nothing.
    """

    final_line = True

    def __init__(self, total: float | None, desc: str, unit: str = "it", *, initial: float = 0,
                 enabled: bool = True, interval: float | None = None, logger: logging.Logger | None = None,
                 unit_scale: bool = False) -> None:
        self.total, self.desc, self.unit = total, desc, unit
        self.interval = LOG_INTERVAL_S if interval is None else interval
        self.n = self.start = initial
        self.enabled = bool(enabled) and not _quiet
        self.log = logger or log
        self.postfix: dict[str, Any] = {}
        self.t0 = self.last_log = _clock()
        self.closed = False
        self.bar = None
        if self.enabled and on_terminal():
            from tqdm import tqdm  # here, not at import: the cli imports this module (trajpool --help stays fast)

            self.bar = tqdm(total=total, initial=initial, desc=desc, unit=unit, unit_scale=unit_scale,
                            dynamic_ncols=True, leave=False)
            _bar_opened()

    def update(self, n: float = 1, **postfix: Any) -> None:
        self.advance_to(self.n + n, **postfix)

    def advance_to(self, pos: float, **postfix: Any) -> None:
        step, self.n = pos - self.n, pos
        self.postfix.update(postfix)
        if self.bar is not None:
            if step:
                self.bar.update(step)
            if postfix:
                self.bar.set_postfix(postfix, refresh=False)
        elif self.enabled and self._due():
            self._log_line()
            self.last_log = _clock()

    def _due(self) -> bool:
        return _clock() - self.last_log >= self.interval

    def elapsed(self) -> float:
        return _clock() - self.t0

    def rate(self) -> float:
        """Units per second since the start (NaN before any time passed)."""
        t = self.elapsed()
        return (self.n - self.start) / t if t > 0 else math.nan

    def eta(self) -> float | None:
        """Seconds left at the rate so far (None without a total or a rate)."""
        r = self.rate()
        if self.total is None or not r > 0:
            return None
        return max(self.total - self.n, 0) / r

    def line(self, final: bool = False) -> str:
        """The log line: ``desc: 120/660 (18 %), 8.1 sim s/s, ETA 1 min 07 s`` (``…: done, 660 in 1 min
        21 s, 8.1 sim s/s`` at the end), then any postfix as ``key=value``."""
        done = _count(self.n) + (f"/{_count(self.total)}" if self.total is not None else "")
        r = self.rate()
        rate = f"{_rate(r)} {self.unit}/s" if math.isfinite(r) else f"? {self.unit}/s"
        if final:
            text = f"{self.desc}: done, {done} in {duration(self.elapsed())}, {rate}"
        else:
            pct = f" ({100 * self.n / self.total:.0f} %)" if self.total else ""
            eta = self.eta()
            text = f"{self.desc}: {done}{pct}, {rate}" + (f", ETA {duration(eta)}" if eta is not None else "")
        extra = ", ".join(f"{k}={v}" for k, v in self.postfix.items())
        return f"{text}, {extra}" if extra else text

    def _log_line(self, final: bool = False) -> None:
        self.log.info("%s", self.line(final))

    def close(self, final: bool = True) -> None:
        """Remove the bar, or log the final line (``final``: the stage finished)."""
        if self.closed:
            return
        self.closed = True
        if self.bar is not None:
            self.bar.close()
            _bar_closed()
        elif self.enabled and final and self.final_line:
            self._log_line(final=True)

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(final=exc_type is None)


class StepProgress(Progress):
    """Training's progress over the steps of an epoch: the bar shows loss and samples/s; off a terminal
    the line ``<desc> step i/n loss L S samples/s`` every ``every`` steps (not by time), no final line."""

    final_line = False

    def __init__(self, total: int, initial: int, desc: str, every: int, enabled: bool,
                 logger: logging.Logger | None = None) -> None:
        super().__init__(total, desc, "step", initial=initial, enabled=enabled, logger=logger)
        self.every = max(every, 1)
        self.loss = self.sps = math.nan

    def step(self, pos: int, loss: float, sps: float) -> None:
        """Step ``pos`` of the epoch done, with its loss and the samples/s so far."""
        self.loss, self.sps = loss, sps
        self.advance_to(pos, loss=f"{loss:.4g}", samples_s=f"{sps:.0f}")

    def _due(self) -> bool:
        return self.n % self.every == 0

    def _log_line(self, final: bool = False) -> None:
        self.log.info("%s step %d/%d loss %.4g %.0f samples/s", self.desc, self.n, self.total, self.loss, self.sps)
