"""The progress display moves with the steps of running runs, live on a terminal and in periodic log lines."""

from __future__ import annotations

import io
import queue

import pytest

from sb3_paramact.experiments.common.progress import Progress, StepReporter


def test_the_line_counts_steps_of_running_runs_and_estimates_time_left() -> None:
    stream = io.StringIO()
    progress = Progress("compare", {"a": 100, "b": 300}, stream, live=False, log_interval=0)
    assert "0.0%" in progress.line() and "eta ?" in progress.line()
    progress.step("a", 50, 100)
    progress.step("b", 150, 300)
    line = progress.line()
    assert " 50.0%" in line and "2 running" in line and "a 50/100" in line and "b 150/300" in line
    assert "eta ?" not in line
    progress.ended("a", True, "finished a")
    assert "runs 1/2 done" in progress.line() and " 62.5%" in progress.line()
    assert "[compare] finished a" in stream.getvalue()


def test_log_lines_are_periodic_and_live_lines_redraw_in_place() -> None:
    log = io.StringIO()
    quiet = Progress("adapt", {"a": 10}, log, live=False, log_interval=3600)
    quiet.refresh(force=True)
    quiet.step("a", 5, 10)
    quiet.refresh()  # within the interval: no new line
    assert log.getvalue().count("\n") == 1
    term = io.StringIO()
    live = Progress("adapt", {"a": 10}, term, live=True)
    live.step("a", 5, 10)
    live.refresh()
    live.close()
    assert "\r\x1b[2K" in term.getvalue() and "50.0%" in term.getvalue()


def test_the_reporter_throttles_and_never_raises() -> None:
    sink: queue.Queue[tuple[str, int, int]] = queue.Queue()
    reporter = StepReporter(sink, "run", interval=3600)
    reporter(1, 10)
    reporter(2, 10)  # throttled
    reporter(10, 10, force=True)
    assert [sink.get_nowait(), sink.get_nowait()] == [("run", 1, 10), ("run", 10, 10)]

    class Broken:
        def put(self, item: object, block: bool = False, timeout: float | None = None) -> None:
            raise OSError("closed")

    StepReporter(Broken(), "run", interval=0)(1, 2)  # does not raise


@pytest.mark.parametrize("columns", [40, 80, 100, 160])
def test_the_live_line_fits_the_terminal(columns: int, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", str(columns))
    runs = {f"Pendulum-v1__ddpg__param__seed{seed}__0123abcd": 20_000 for seed in range(5)}
    term = io.StringIO()
    live = Progress("compare", runs, term, live=True)
    for seed in range(3):
        live.step(f"Pendulum-v1__ddpg__param__seed{seed}__0123abcd", 5_000, 20_000)
        live.refresh()
    live.ended("Pendulum-v1__ddpg__param__seed0__0123abcd", True, "finished seed 0")
    live.close()
    drawn = [part for chunk in term.getvalue().split("\r\x1b[2K") for part in chunk.split("\n") if part]
    assert drawn and all(len(line) < columns for line in drawn), max(drawn, key=len)
    assert any("15%" in line or "15.0%" in line for line in drawn)  # 3 x 5000 of 5 x 20000 steps
    assert len(live.line()) > 100  # whole, as in a log file


def test_with_every_run_reused_the_line_says_nothing_to_train() -> None:
    stream = io.StringIO()
    progress = Progress("compare", {}, stream, live=False)
    progress.steps = {}  # what run_tasks sets when every run has a verified record
    progress.message("0 runs to do, 10 already finished")
    assert "nothing to train: every run is reused" in stream.getvalue()
    assert "0/0" not in stream.getvalue() and "eta ?" not in stream.getvalue()
