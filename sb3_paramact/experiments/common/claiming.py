"""Which runs of an output folder this process does: each run is claimed just before it starts.

A claim is a lock file ``<out>/claims/<run_id>.lock`` (:mod:`~sb3_paramact.experiments.common.locks`)
held until the run's record (or error) is written, so two processes on one folder never train the same
run: they split the grid between them. A run claimed by another process is set aside; when this process
has nothing else to do it waits for those claims, then reuses the record the other process wrote, or runs
the task itself if that process ended without one.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

from sb3_paramact.common.atomic import WriteFailed
from sb3_paramact.experiments.common.locks import FileLock, holder, owner_note, try_lock
from sb3_paramact.experiments.common.progress import Progress
from sb3_paramact.experiments.common.records import RunStore


class Schedule:
    """The tasks still to start, handed out one at a time by :meth:`next`, each claimed first.

    :param tasks: The tasks without a finished record
    :param store: The output folder's records
    :param progress: For messages while waiting
    :param reused: Gets the ids of tasks another process finished meanwhile
    """

    def __init__(self, tasks: Sequence[Any], store: RunStore, progress: Progress, reused: list[str]) -> None:
        self.store, self.progress, self.reused = store, progress, reused
        self.claims_dir = store.root / "claims"
        self.waiting = list(tasks)
        self.elsewhere: list[Any] = []
        self.held: dict[str, FileLock] = {}
        self.note = owner_note()
        #: A handed-out group's run id -> its members' run ids (a group that fails fails for each member).
        self.groups: dict[str, list[str]] = {}

    def _path(self, run_id: str) -> Any:
        self.store.path(run_id)  # checks the id
        return self.claims_dir / f"{run_id}.lock"

    def _claim_group(self, group: Any) -> Any | None:
        """Claim each member of ``group``; the group of those claimed (None if none), the others set aside."""
        claimed = []
        for member in group.members:
            if self._claim(member):
                claimed.append(member)
        if not claimed:
            return None
        part = group.of(claimed)
        self.groups[part.run_id] = [member.run_id for member in claimed]
        return part

    def _claim(self, task: Any) -> bool:
        """Claim ``task``: True if this process now holds it; else it is set aside or was done meanwhile."""
        path = self._path(task.run_id)
        try:
            lock = try_lock(path, self.note)
        except OSError as error:
            raise WriteFailed(error.errno, error.strerror or str(error), str(path)) from error
        if lock is None:
            self.elsewhere.append(task)
            return False
        if self.store.is_done(task.run_id):  # finished by another process since we looked
            lock.release()
            self.reused.append(task.run_id)
            self.progress.steps.pop(task.run_id, None)
            return False
        self.held[task.run_id] = lock
        return True

    def parts(self, output: Any) -> list[Any]:
        """The per-run outputs in ``output``: a group's parts, a failed group's error for each member, or itself."""
        members = self.groups.pop(output.run_id, None)
        if output.parts or members is None:
            return list(output.parts) or [output]
        return [type(output)(run_id, None, error=output.error) for run_id in members]

    def next(self) -> Any | None:
        """Claim and return the next task to run; None when every remaining one is done or held elsewhere."""
        while self.waiting:
            task = self.waiting.pop(0)
            if hasattr(task, "members"):
                group = self._claim_group(task)
                if group is not None:
                    return group
                continue
            if self._claim(task):
                return task
        return None

    def release(self, run_id: str) -> None:
        """Drop the claim on ``run_id`` (its record or error is written)."""
        lock = self.held.pop(run_id, None)
        if lock is not None:
            lock.release()

    def release_all(self) -> None:
        """Drop every claim this process holds."""
        for run_id in list(self.held):
            self.release(run_id)

    def wait_elsewhere(self, poll_seconds: float, sleep: Callable[[float], None] = time.sleep) -> bool:
        """Wait until some run held by another process is free again; False if there is none to wait for."""
        if not self.elsewhere:
            return False
        names = sorted({holder(self._path(task.run_id)) for task in self.elsewhere})
        self.progress.message(
            f"waiting for {len(self.elsewhere)} runs that another process is doing ({'; '.join(names)}; "
            f"claims in {self.claims_dir})"
        )
        while True:
            for task in list(self.elsewhere):
                lock = try_lock(self._path(task.run_id))
                if lock is not None:
                    lock.release()
                    self.elsewhere.remove(task)
                    self.waiting.append(task)
            if self.waiting:
                return True
            self.progress.refresh()
            sleep(poll_seconds)
