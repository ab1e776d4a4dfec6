"""A local pool of worker processes that end when their driver ends, however it ends.

Each worker talks to the driver over a pipe of its own (tasks in; step reports and outputs back) and
holds the read end of a *lifeline*, a pipe whose write end only the driver has: when the driver exits or
is killed (SIGKILL included), the lifeline reads end-of-file and the worker removes its run's temporary
folder and exits. SIGTERM and SIGINT (``timeout``, Ctrl-C to the process group) end a worker the same
way. A worker that dies alone fails its run only; the pool starts another for the runs still to do.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import threading
from collections.abc import Callable, Generator
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any

from sb3_paramact.experiments.common import scratch
from sb3_paramact.experiments.common.execution import RunOutput, safe_execute
from sb3_paramact.experiments.common.progress import Progress

#: Seconds a stopped worker has to exit before it is killed.
STOP_SECONDS = 10.0


class _PipeSink:
    """The worker's side of the step reports."""

    def __init__(self, conn: Connection) -> None:
        self.conn = conn

    def put(self, item: Any, block: bool = False, timeout: float | None = None) -> None:
        self.conn.send(("step", item))


def _exit_now(code: int) -> None:
    scratch.abandon()
    os._exit(code)


def _on_signal(signum: int, frame: Any) -> None:
    _exit_now(128 + signum)


def _watch(lifeline: Connection) -> None:
    with contextlib.suppress(EOFError, OSError):
        lifeline.recv()
    _exit_now(1)


def worker_main(conn: Connection, lifeline: Connection, execute: Callable[..., RunOutput]) -> None:
    """A worker's loop: run each task received on ``conn`` until ``None`` or the driver's end.

    :param conn: This worker's pipe to the driver
    :param lifeline: Read end of the lifeline (see the module's docstring)
    :param execute: ``execute(task, reporter) -> RunOutput``
    """
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, _on_signal)
    threading.Thread(target=_watch, args=(lifeline,), daemon=True).start()
    sink = _PipeSink(conn)
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            _exit_now(1)
        if task is None:
            return
        output = safe_execute(execute, task, sink)
        try:
            conn.send(("output", output))
        except OSError:
            _exit_now(1)


@dataclass
class _Worker:
    process: Any
    conn: Connection
    task: Any = None


def _died(worker: _Worker) -> RunOutput:
    worker.process.join(STOP_SECONDS)
    code = worker.process.exitcode
    how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}"
    return RunOutput(
        worker.task.run_id, None, error=f"RuntimeError: the worker process {worker.process.pid} died ({how})"
    )


def run_pool(
    next_task: Callable[[], Any | None],
    execute: Callable[..., RunOutput],
    workers: int,
    progress: Progress,
    refresh_seconds: float = 2.0,
) -> Generator[RunOutput, None, None]:
    """Run the tasks ``next_task()`` hands out (until None) on ``workers`` processes; yield each output.

    Closing the generator (or an exception in the consumer) stops every worker and waits for it.

    :param next_task: The next task to start, or None when there is none
    :param execute: ``execute(task, reporter) -> RunOutput``, a module-level function
    :param workers: Processes at most
    :param progress: Receives the step reports
    :param refresh_seconds: Most seconds between two refreshes of ``progress``
    """
    context = multiprocessing.get_context("spawn")
    lifeline, lifeline_end = context.Pipe(duplex=False)
    idle: list[_Worker] = []
    busy: list[_Worker] = []
    every: list[_Worker] = []

    def start() -> _Worker:
        here, there = context.Pipe()
        process = context.Process(target=worker_main, args=(there, lifeline, execute), name="sb3-paramact-worker")
        process.start()
        there.close()
        worker = _Worker(process, here)
        every.append(worker)
        return worker

    def feed() -> None:
        while len(busy) < workers:
            task = next_task()
            if task is None:
                return
            worker = idle.pop() if idle else start()
            worker.task = task
            progress.step(task.run_id, 0, task.total_steps)
            worker.conn.send(task)
            busy.append(worker)

    try:
        feed()
        while busy:
            ready = wait([w.conn for w in busy] + [w.process.sentinel for w in busy], timeout=refresh_seconds)
            for worker in list(busy):
                output = None
                if worker.conn in ready:
                    try:
                        kind, payload = worker.conn.recv()
                    except (EOFError, OSError):
                        kind, payload = "died", None
                    if kind == "step":
                        progress.step(*payload)
                        continue
                    output = payload if kind == "output" else _died(worker)
                elif worker.process.sentinel in ready and not worker.conn.poll():
                    output = _died(worker)
                if output is None:
                    continue
                busy.remove(worker)
                if worker.process.is_alive():
                    idle.append(worker)
                yield output
            progress.refresh()
            feed()
    finally:
        _stop(every, busy)
        lifeline.close()
        lifeline_end.close()


def _stop(every: list[_Worker], busy: list[_Worker]) -> None:
    """Ask idle workers to leave, stop busy ones (SIGTERM: they remove their folders), kill what lingers."""
    for worker in every:
        if worker.process.is_alive():
            if worker in busy:
                worker.process.terminate()
            else:
                try:
                    worker.conn.send(None)
                except OSError:
                    worker.process.terminate()
    for worker in every:
        worker.process.join(STOP_SECONDS)
        if worker.process.is_alive():
            worker.process.kill()
            worker.process.join()
        worker.conn.close()
