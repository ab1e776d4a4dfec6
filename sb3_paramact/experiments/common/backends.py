"""Running a grid of tasks: in this process, on a local process pool, or on Ray; with resumption and progress.

A task is any picklable object with a ``run_id`` and a ``total_steps``; ``execute(task, reporter)`` runs
it in a worker and returns a :class:`RunOutput` (it must not raise). A group task (:class:`GroupTask`: several
runs trained together in one worker, such as the seeds of the stacked engine) is made by ``run_tasks``'s
``group`` from the runs still to do; each member is claimed and recorded as a run of its own. Workers hand
back their files as bytes, so the same code serves Ray workers that do not share the driver's disk. Only the
driver writes to the output folder, each file atomically and the run's record last (see :class:`RunStore`), so a kill at
any moment leaves no half-written result, and a run counts as finished exactly when its record verifies.
Each run is claimed before it starts (:mod:`~sb3_paramact.experiments.common.claiming`), so processes
on one folder split its grid; local workers end with their driver (:mod:`~.pool`), and runs keep their
temporary files in folders that go away however they end (:mod:`~.scratch`).
"""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Generator, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TextIO

from sb3_paramact.common.atomic import WriteFailed, atomic_write_text
from sb3_paramact.experiments.common import scratch
from sb3_paramact.experiments.common.claiming import Schedule
from sb3_paramact.experiments.common.execution import Execute, RunOutput, safe_execute
from sb3_paramact.experiments.common.pool import run_pool
from sb3_paramact.experiments.common.progress import Progress
from sb3_paramact.experiments.common.records import RunStore

BACKENDS: tuple[str, ...] = ("local", "ray")
#: Seconds between two refreshes of the progress display while runs are going.
REFRESH_SECONDS = 2.0


class Task(Protocol):
    """What a backend runs: identified by ``run_id``, ``total_steps`` long (for the progress display)."""

    @property
    def run_id(self) -> str: ...

    @property
    def total_steps(self) -> int: ...


class GroupTask(Protocol):
    """Several tasks run together by one ``execute`` call, which returns one :attr:`RunOutput.parts` per member.

    ``run_id`` and ``total_steps`` are the first member's (the claim and the progress of each member are its own).
    """

    @property
    def members(self) -> Sequence[Task]: ...

    @property
    def run_id(self) -> str: ...

    @property
    def total_steps(self) -> int: ...

    def of(self, members: Sequence[Any]) -> GroupTask:
        """The same group with only ``members`` (those this process could claim)."""
        ...


class BackendUnavailable(RuntimeError):
    """The backend cannot run anything (e.g. no Ray cluster at the address given)."""


class Interrupted(KeyboardInterrupt):
    """SIGTERM or SIGHUP reached the driver; raised where it was, so that every ``finally`` runs.

    :param signum: The signal
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


@contextlib.contextmanager
def interruptible() -> Iterator[None]:
    """Turn SIGTERM and SIGHUP into :class:`Interrupted` while the block runs (in the main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: Any) -> None:
        raise Interrupted(signum)

    names = [name for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name)]
    previous = {name: signal.signal(getattr(signal, name), interrupt) for name in names}
    try:
        yield
    finally:
        for name, handler in previous.items():
            signal.signal(getattr(signal, name), handler)


#: What stops a grid early, each told in one line by :func:`stop_message`.
GRID_STOPS: tuple[type[BaseException], ...] = (KeyboardInterrupt, WriteFailed, BackendUnavailable)


def stop_message(label: str, error: BaseException) -> tuple[str, int]:
    """The line to print and the exit code for a grid stopped by ``error`` (one of :data:`GRID_STOPS`).

    :param label: The command (``compare``, ``adapt``)
    :param error: What stopped it
    """
    kept = "finished runs kept; rerun to resume"
    if isinstance(error, WriteFailed):
        return f"[{label}] cannot write {error.filename}: {error.strerror}; {kept}", 1
    if isinstance(error, BackendUnavailable):
        return f"sb3-paramact {label}: error: {error}", 2
    signum = getattr(error, "signum", signal.SIGINT)
    return f"[{label}] interrupted ({signal.Signals(signum).name}): {kept}", 128 + signum


@dataclass
class GridResult:
    """What happened: runs finished now, reused (finished before), redone after damage, and failed."""

    finished: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    damaged: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)


def ray_missing_message() -> str:
    return "the ray backend needs Ray: pip install 'sb3-paramact[ray]' (or pip install 'ray[default]')"


def _drain(sink: Any, progress: Progress) -> None:
    while True:
        try:
            run_id, done, total = sink.get_nowait()
        except (queue.Empty, EOFError, OSError):
            return
        except Exception:  # ray.util.queue.Empty is not queue.Empty
            return
        progress.step(run_id, done, total)


def _single_threaded_env() -> None:
    # One torch thread per worker; set before the children start so that no library in them spawns more.
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(name, "1")


def _run_inline(
    next_task: Callable[[], Any | None], execute: Execute, progress: Progress
) -> Generator[RunOutput, None, None]:
    sink: queue.Queue[Any] = queue.Queue()

    class Forward:
        def put(self, item: Any, block: bool = False, timeout: float | None = None) -> None:
            sink.put(item)
            _drain(sink, progress)
            progress.refresh()

    while (task := next_task()) is not None:
        progress.step(task.run_id, 0, task.total_steps)
        yield safe_execute(execute, task, Forward())


def check_ray_address(address: str | None, timeout: float = 5.0) -> None:
    """Refuse a ``--ray-address`` HOST:PORT that nothing answers on (Ray itself would wait, then raise).

    ``None``, ``auto``, ``local`` and other forms are left to Ray.

    :raises ValueError: naming the address and why it cannot be reached
    """
    if not address:
        return
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit() or not host:
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as error:
        raise ValueError(
            f"--ray-address {address}: no Ray cluster answers there ({error.strerror or error}); start one with "
            "'ray start --head' or leave --ray-address out to start a local one"
        ) from None


def check_backend(backend: str, ray_address: str | None) -> None:
    """Refuse the ray backend without Ray installed, or at an address where no cluster answers.

    :raises ValueError: saying what to install or which address fails
    """
    if backend != "ray":
        return
    try:
        import ray  # noqa: F401
    except ImportError:
        raise ValueError(ray_missing_message()) from None
    check_ray_address(ray_address)


#: Times Ray reruns a task whose worker process or node died (the run starts again from its first step).
RAY_TASK_RETRIES = 3
#: Packages that must have the driver's version on every node: they decide what a run trains and tests on.
NODE_PACKAGES: tuple[str, ...] = ("stable-baselines3", "sb3-contrib", "gymnasium")
#: Seconds each node has to set up the package and answer the first task.
NODE_CHECK_SECONDS = 300.0


def ray_runtime_env() -> dict[str, Any]:
    """The ``runtime_env`` of the ray backend's tasks: this process's copy of the package, shipped to every node.

    Ray uploads the package's folder once per cluster and puts it first on each worker's path, so a node runs
    the driver's code whether it has the package installed or not (its dependencies it must have).
    """
    import sb3_paramact

    return {"py_modules": [str(Path(sb3_paramact.__file__).resolve().parent)], "excludes": ["__pycache__/", "*.pyc"]}


def version_probe() -> Callable[[], dict[str, str]]:
    """What a node runs first: its address, and the versions of sb3_paramact (as imported) and of
    :data:`NODE_PACKAGES`, or the import's error. A closure, which Ray sends by value: it runs where the package
    cannot be imported."""
    packages = NODE_PACKAGES

    def versions() -> dict[str, str]:
        import platform
        from importlib import metadata

        import ray

        report = {"node": ray.util.get_node_ip_address(), "python": platform.python_version()}
        try:
            import sb3_paramact
        except Exception as error:  # what a node lacks is the package's own dependencies
            return {**report, "error": f"cannot import sb3_paramact ({type(error).__name__}: {error})"}
        report["sb3-paramact"] = sb3_paramact.__version__
        report["sb3-paramact-file"] = sb3_paramact.__file__
        for name in packages:
            try:
                report[name] = metadata.version(name)
            except metadata.PackageNotFoundError:
                report[name] = "not installed"
        return report

    return versions


def node_refusal(driver: dict[str, str], reports: list[dict[str, str]]) -> str | None:
    """The reason the grid cannot run on these nodes (the first node that lacks something), or None.

    :param driver: What :func:`version_probe` finds in this process
    :param reports: What it finds on each node
    """
    for report in reports:
        node = f"Ray node {report['node']}"
        if "error" in report:
            return f"{node} {report['error']}; install the package's dependencies there (pip install -e '.[ray]')"
        for name in ("sb3-paramact", *NODE_PACKAGES):
            if report.get(name) != driver.get(name):
                return (
                    f"{node} has {name} {report.get(name)}, this driver {driver.get(name)}; install the same "
                    f"version on every node"
                )
    return None


def check_ray_nodes(ray: Any, runtime_env: dict[str, Any], timeout: float = NODE_CHECK_SECONDS) -> int:
    """Run one tiny task on each live node with CPUs; refuse the cluster if a node cannot run the grid's tasks.

    :param ray: The ``ray`` module, connected
    :param runtime_env: What the tasks run with (:func:`ray_runtime_env`)
    :param timeout: Seconds all nodes have to answer
    :returns: The number of nodes checked
    :raises BackendUnavailable: naming the node and what it lacks or has in another version
    """
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    versions = version_probe()
    nodes = [node for node in ray.nodes() if node.get("Alive") and node.get("Resources", {}).get("CPU", 0) > 0]
    probe = ray.remote(num_cpus=0, runtime_env=runtime_env, max_retries=RAY_TASK_RETRIES)(versions)
    refs = {
        probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(node["NodeID"], soft=False)).remote(): node
        for node in nodes
    }
    reports = []
    deadline = time.monotonic() + timeout
    for ref, node in refs.items():
        try:
            reports.append(ray.get(ref, timeout=max(0.0, deadline - time.monotonic())))
        except Exception as error:
            first = (str(error).strip().splitlines() or [""])[0]
            name = node.get("NodeManagerAddress", node["NodeID"])
            reports.append({"node": name, "error": f"cannot run a task ({type(error).__name__}: {first})"})
    refusal = node_refusal(versions(), reports)
    if refusal:
        raise BackendUnavailable(refusal)
    return len(nodes)


def _ray_output(ray: Any, ref: Any, task: Any) -> RunOutput:
    """The output of a finished Ray task, or a failed run where Ray could not run it (its retries spent)."""
    try:
        return ray.get(ref)  # type: ignore[no-any-return]
    except Exception as error:
        first = (str(error).strip().splitlines() or [""])[0]
        return RunOutput(task.run_id, None, error=f"{type(error).__name__}: {first}")


def _run_ray(
    next_task: Callable[[], Any | None], execute: Execute, address: str | None, progress: Progress
) -> Generator[RunOutput, None, None]:
    try:
        import ray
        from ray.util.queue import Queue as RayQueue
    except ImportError as error:
        raise RuntimeError(ray_missing_message()) from error
    first_task = next_task()
    if first_task is None:  # every run is reused or another process's: no cluster to reach
        return
    from sb3_paramact import __version__

    runtime_env = ray_runtime_env()
    shipped = runtime_env["py_modules"][0]  # ray.init replaces it with the package's URI in the cluster
    started_here = not ray.is_initialized()
    if started_here:
        try:
            ray.init(address=address, include_dashboard=False, log_to_driver=False, runtime_env=runtime_env)
        except Exception as error:
            first = (str(error).strip().splitlines() or [""])[0]
            raise BackendUnavailable(
                f"--ray-address {address or '(local)'}: Ray did not start ({type(error).__name__}: {first})"
            ) from error
    try:
        nodes = check_ray_nodes(ray, runtime_env)
        progress.message(f"Ray: {nodes} nodes run sb3-paramact {__version__} from {shipped}")
        sink = RayQueue(maxsize=10_000)
        remote = ray.remote(num_cpus=1, runtime_env=runtime_env, max_retries=RAY_TASK_RETRIES)(safe_execute)
        pending = {remote.remote(execute, first_task, sink): first_task}
        # Claim only what the cluster can start now, so that other drivers on the folder take the rest.
        while True:
            cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
            while len(pending) < cpus and (task := next_task()) is not None:
                pending[remote.remote(execute, task, sink)] = task
            if not pending:
                break
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=REFRESH_SECONDS)
            _drain(sink, progress)
            progress.refresh()
            for ref in ready:
                yield _ray_output(ray, ref, pending.pop(ref))
    finally:
        if started_here:
            ray.shutdown()


def pending_tasks(tasks: Sequence[Any], store: RunStore, progress_message: Callable[[str], None]) -> GridResult:
    """Sort ``tasks`` into reused (a record that verifies) and to do; damaged records are moved aside."""
    result = GridResult()
    for task in tasks:
        damage = store.verify(task.run_id)
        if damage is None:
            result.skipped.append(task.run_id)
        elif damage.reason != "no record":
            try:
                moved = store.quarantine(damage)
            except FileNotFoundError:  # another process on the folder moved it first
                continue
            progress_message(f"damaged record {damage.path}: {damage.reason}; moved to {moved.name}, run redone")
            result.damaged.append(task.run_id)
    return result


def run_tasks(
    tasks: Sequence[Any],
    execute: Execute,
    store: RunStore,
    *,
    label: str,
    workers: int = 1,
    backend: str = "local",
    ray_address: str | None = None,
    stream: TextIO = sys.stderr,
    on_output: Callable[[RunOutput], str] | None = None,
    group: Callable[[list[Any]], list[Any]] | None = None,
) -> GridResult:
    """Execute every task without a verified record in ``store``; the others are reused.

    :param tasks: The grid (objects with ``run_id`` and ``total_steps``, picklable)
    :param execute: ``execute(task, reporter) -> RunOutput``, a module-level function (it is pickled)
    :param store: Where records and files go
    :param label: The command's name, for the progress display
    :param workers: Runs at once on the local backend (1: in this process)
    :param backend: ``"local"`` or ``"ray"``
    :param ray_address: Address of a Ray cluster; None starts a local Ray instance
    :param stream: Where progress goes
    :param on_output: Returns the line printed for each finished run
    :param group: Makes the tasks still to do into the tasks to hand out, some of them :class:`GroupTask`
        (``execute`` must then take both kinds)
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    progress = Progress(label, {}, stream)
    scratch.sweep()
    result = pending_tasks(tasks, store, progress.message)
    todo = [task for task in tasks if task.run_id not in result.skipped]
    progress.steps = {task.run_id: int(task.total_steps) for task in todo}
    progress.message(f"{len(todo)} runs to do, {len(result.skipped)} already finished in {store.root}")
    _single_threaded_env()
    schedule = Schedule(group(todo) if group else todo, store, progress, result.skipped)
    errors = store.root / "errors"
    try:
        with interruptible():
            while True:
                if backend == "ray":
                    outputs = _run_ray(schedule.next, execute, ray_address, progress)
                elif workers == 1:
                    outputs = _run_inline(schedule.next, execute, progress)
                else:
                    outputs = run_pool(schedule.next, execute, workers, progress, REFRESH_SECONDS)
                with contextlib.closing(outputs):
                    for output in outputs:
                        for part in schedule.parts(output):
                            _keep(part, store, errors, result, progress, on_output)
                            schedule.release(part.run_id)
                if not schedule.wait_elsewhere(REFRESH_SECONDS):
                    break
    finally:
        schedule.release_all()
        progress.close()
        scratch.sweep()
    return result


def _keep(
    output: RunOutput,
    store: RunStore,
    errors: Path,
    result: GridResult,
    progress: Progress,
    on_output: Callable[[RunOutput], str] | None,
) -> None:
    """Write a finished run's files and record (or a failed run's error) and say so."""
    if output.record is None:
        atomic_write_text(errors / f"{output.run_id}.txt", output.error or "unknown error")
        result.failed[output.run_id] = output.error or ""
        last = (output.error or "").strip().splitlines()[-1:] or ["?"]
        progress.ended(output.run_id, False, f"FAILED {output.run_id}: {last[0]}")
        return
    store.save(output.record, output.files)
    (errors / f"{output.run_id}.txt").unlink(missing_ok=True)
    result.finished.append(output.run_id)
    text = on_output(output) if on_output else f"finished {output.run_id}"
    progress.ended(output.run_id, True, text)
