"""Progress of a grid as the work moves: steps done in each running run, runs finished, time left.

Workers report ``(run_id, steps_done, steps_total)`` through a queue while they train; the driver feeds
each report to :class:`Progress`, which redraws one live line on a terminal, and writes a plain line
every ``log_interval`` seconds (and at every finished or failed run) when the stream is a log file.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
import time
from collections.abc import Sequence
from typing import Any, Protocol, TextIO

from stable_baselines3.common.callbacks import BaseCallback


class StepSink(Protocol):
    """Where a worker's step reports go (a queue of the backend)."""

    def put(self, item: Any, block: bool = ..., timeout: float | None = ...) -> None: ...


class StepReporter:
    """Called by a worker with its steps done; sends at most one report per ``interval`` seconds.

    :param sink: The backend's queue (None: reports are dropped)
    :param run_id: The run these steps belong to
    :param interval: Least seconds between two reports
    """

    def __init__(self, sink: StepSink | None, run_id: str, interval: float = 1.0) -> None:
        self.sink, self.run_id, self.interval = sink, run_id, interval
        self._last = -float("inf")

    def __call__(self, done: int, total: int, force: bool = False) -> None:
        now = time.monotonic()
        if self.sink is None or (not force and now - self._last < self.interval):
            return
        self._last = now
        with contextlib.suppress(Exception):  # a full or closed queue must never stop a run
            self.sink.put((self.run_id, int(done), int(total)), block=False)


class StepReportCallback(BaseCallback):
    """An SB3 callback that reports the model's steps to a :class:`StepReporter` during ``learn``.

    :param reporter: Where the steps go
    :param total: Steps of the whole run (``offset`` + this ``learn``'s steps, for runs of several phases)
    :param offset: Steps done before this ``learn``
    """

    def __init__(self, reporter: StepReporter, total: int, offset: int = 0) -> None:
        super().__init__()
        self.reporter, self.total, self.offset = reporter, total, offset
        self._start = 0

    def _on_training_start(self) -> None:
        self._start = self.num_timesteps

    def _on_step(self) -> bool:
        self.reporter(self.offset + self.num_timesteps - self._start, self.total)
        return True


def clock(seconds: float) -> str:
    """``h:mm:ss``."""
    minutes, secs = divmod(int(seconds), 60)
    return f"{minutes // 60:d}:{minutes % 60:02d}:{secs:02d}"


class Progress:
    """The grid's progress display.

    :param label: The command, shown first (``compare``, ``adapt``)
    :param steps: Run id -> steps of that run (the runs this invocation executes)
    :param stream: Where the display goes
    :param live: Redraw one line in place (default: when ``stream`` is a terminal)
    :param log_interval: Seconds between two plain lines when not live
    """

    def __init__(
        self,
        label: str,
        steps: dict[str, int],
        stream: TextIO = sys.stderr,
        live: bool | None = None,
        log_interval: float = 30.0,
    ) -> None:
        self.label, self.stream = label, stream
        self._planned = bool(steps)
        self._steps = dict(steps)
        self.live = bool(getattr(stream, "isatty", lambda: False)()) if live is None else live
        self.log_interval = log_interval
        self.start = time.monotonic()
        self.running: dict[str, int] = {}
        self.finished: list[str] = []
        self.failed: list[str] = []
        self._last_line = -float("inf")
        self._drawn = False

    @property
    def steps(self) -> dict[str, int]:
        """Run id -> steps of that run; setting it declares the runs of this invocation."""
        return self._steps

    @steps.setter
    def steps(self, steps: dict[str, int]) -> None:
        self._steps, self._planned = dict(steps), True

    @property
    def total_steps(self) -> int:
        return max(sum(self.steps.values()), 1)

    def steps_done(self) -> int:
        """Steps of finished and failed runs, plus the steps reported by running ones."""
        ended = sum(self.steps.get(run_id, 0) for run_id in [*self.finished, *self.failed])
        return ended + sum(self.running.values())

    def step(self, run_id: str, done: int, total: int) -> None:
        """A worker's report: ``run_id`` has done ``done`` of ``total`` steps."""
        if run_id in self.finished or run_id in self.failed:
            return
        self.steps[run_id] = max(self.steps.get(run_id, 0), total)
        self.running[run_id] = min(done, total)

    def ended(self, run_id: str, ok: bool, message: str) -> None:
        """``run_id`` finished (``ok``) or failed; ``message`` is printed on a line of its own."""
        self.running.pop(run_id, None)
        (self.finished if ok else self.failed).append(run_id)
        self._print_event(message)

    def line(self, width: int | None = None) -> str:
        """The status line, cut to ``width`` characters (None: whole)."""
        if not self.steps:
            what = "nothing to train: every run is reused" if self._planned else "checking finished runs"
            return _fit(f"[{self.label}] {what}", width)
        elapsed = time.monotonic() - self.start
        fraction = min(self.steps_done() / self.total_steps, 1.0)
        eta = clock(elapsed / fraction * (1 - fraction)) if fraction > 0 else "?"
        bar_width = 20
        bar = "#" * int(fraction * bar_width) + "-" * (bar_width - int(fraction * bar_width))
        ended = len(self.finished) + len(self.failed)
        counts = f"runs {ended}/{len(self.steps)} done ({len(self.failed)} failed), {len(self.running)} running"
        times = f"elapsed {clock(elapsed)}, eta {eta}"
        heads = [  # the longest that fits is shown
            f"[{self.label}] [{bar}] {fraction:6.1%} | {counts} | {times}",
            f"[{self.label}] {fraction:.1%} | {counts} | {times}",
            f"[{self.label}] {fraction:.1%} | runs {ended}/{len(self.steps)} done, {len(self.failed)} failed, "
            f"{len(self.running)} running | eta {eta}",
            f"[{self.label}] {fraction:.0%} | runs {ended}/{len(self.steps)} | eta {eta}",
        ]
        running = [
            f"{_short(run_id)} {done}/{self.steps.get(run_id, 0)}" for run_id, done in sorted(self.running.items())
        ]
        if width is None:
            return heads[0] + (" | " + ", ".join(running) if running else "")
        text = next((head for head in heads if len(head) <= width), None)
        if text is None:
            return _fit(heads[-1], width)
        for shown, entry in enumerate(running):  # as many running runs as fit, then "+N more"
            rest = len(running) - shown - 1
            more = f", +{rest} more" if rest else ""
            if len(text) + 3 + len(entry) + len(more) > width:
                left = f", +{rest + 1} more"
                return text + (left if shown and len(text) + len(left) <= width else "")
            text += (", " if shown else " | ") + entry
        return text

    def refresh(self, force: bool = False) -> None:
        """Redraw (live) or write a line if ``log_interval`` has passed since the last one."""
        now = time.monotonic()
        if self.live:
            self.stream.write("\r\x1b[2K" + self.line(terminal_width(self.stream) - 1))
            self._drawn = True
        elif force or now - self._last_line >= self.log_interval:
            self.stream.write(self.line() + "\n")
            self._last_line = now
        self.stream.flush()

    def message(self, text: str) -> None:
        """A line of its own (above the live line)."""
        self._print_event(text)

    def close(self) -> None:
        """End the live line."""
        if self.live and self._drawn:
            self.stream.write("\r\x1b[2K" + self.line(terminal_width(self.stream) - 1) + "\n")
            self.stream.flush()
            self._drawn = False

    def _print_event(self, text: str) -> None:
        if self.live and self._drawn:
            self.stream.write("\r\x1b[2K")
        self.stream.write(f"[{self.label}] {text}\n")
        self.refresh(force=True)


def terminal_width(stream: TextIO) -> int:
    """Columns of the terminal ``stream`` writes to: ``COLUMNS`` if set, else the terminal's, else 80."""
    with contextlib.suppress(ValueError):
        columns = int(os.environ.get("COLUMNS", ""))
        if columns > 0:
            return columns
    with contextlib.suppress(AttributeError, OSError, ValueError):
        return os.get_terminal_size(stream.fileno()).columns
    return shutil.get_terminal_size((80, 24)).columns


def _fit(text: str, width: int | None) -> str:
    if width is None or len(text) <= width:
        return text
    return text[: max(width - 1, 0)] + "…"


def _short(run_id: str, keep: int = 48) -> str:
    return run_id if len(run_id) <= keep else run_id[: keep - 1] + "…"


def summary_counts(finished: Sequence[str], skipped: Sequence[str], failed: Sequence[str]) -> str:
    """``N runs finished, M reused, K failed``."""
    return f"{len(finished)} runs finished, {len(skipped)} reused, {len(failed)} failed"
