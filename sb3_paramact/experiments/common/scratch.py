"""A run's temporary folder (TensorBoard logs, checkpoints) that goes away however the run ends.

A run that ends, fails or is stopped by SIGTERM/SIGINT removes its folder itself (:func:`scratch_folder`,
:func:`abandon`). A process killed outright cannot, so each folder is named with its owner's pid and holds
a lock file that the owner keeps locked: :func:`sweep` removes every folder whose lock is free, which
proves its owner dead (the grid's driver sweeps when it starts and when it ends).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

from sb3_paramact.experiments.common.locks import owner_note, try_lock

#: How the folders are named in the system's temporary folder: ``<PREFIX><pid>-<random>``.
PREFIX = "sb3-paramact-work-"
OWNER_FILE = ".owner.lock"
_ACTIVE: set[Path] = set()


@contextlib.contextmanager
def scratch_folder() -> Iterator[Path]:
    """A new folder for one run, removed when the block ends.

    While the block runs, ``SB3_LOGDIR`` points into the folder: SB3 makes an (empty) log folder in the
    system's temporary folder at every ``learn`` without TensorBoard, which would otherwise stay there.
    """
    # Made under a hidden name and renamed once locked, so that a sweep never sees it unlocked.
    hidden = Path(tempfile.mkdtemp(prefix=f".{PREFIX}{os.getpid()}-"))
    try:
        lock = try_lock(hidden / OWNER_FILE, owner_note())
    except OSError:
        shutil.rmtree(hidden, ignore_errors=True)  # a full disk: leave no folder for a sweep to find
        raise
    path = hidden.with_name(hidden.name[1:])
    os.rename(hidden, path)
    if lock is not None:
        lock.path = path / OWNER_FILE
    _ACTIVE.add(path)
    previous = os.environ.get("SB3_LOGDIR")
    os.environ["SB3_LOGDIR"] = str(path / "sb3-logs")
    try:
        yield path
    finally:
        if previous is None:
            os.environ.pop("SB3_LOGDIR", None)
        else:
            os.environ["SB3_LOGDIR"] = previous
        _ACTIVE.discard(path)
        shutil.rmtree(path, ignore_errors=True)
        if lock is not None:
            lock.release(remove=False)


def abandon() -> None:
    """Remove the folders of the runs going on in this process (before it exits without unwinding)."""
    for path in list(_ACTIVE):
        shutil.rmtree(path, ignore_errors=True)
        _ACTIVE.discard(path)


def _pid_gone(name: str) -> bool:
    pid = name.lstrip(".")[len(PREFIX) :].split("-", 1)[0]
    if not pid.isdigit() or sys.platform == "win32":
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except OSError:
        return False
    return False


def sweep(root: Path | None = None) -> list[Path]:
    """Remove the run folders in ``root`` (default: the system's temporary folder) whose owner is dead.

    A folder counts as dead when its lock is free; one still under its hidden first name (its owner died
    while making it) when no process has its pid. Folders of live processes and of other users are kept.

    :return: The folders removed
    """
    root = Path(root or tempfile.gettempdir())
    removed = []
    for path in sorted(root.glob("." + PREFIX + "*")):
        if path.is_dir() and _pid_gone(path.name):
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
    for path in sorted(root.glob(PREFIX + "*")):
        if path in _ACTIVE or not (path / OWNER_FILE).is_file():
            continue
        try:
            lock = try_lock(path / OWNER_FILE)
        except OSError:
            continue
        if lock is None:
            continue
        shutil.rmtree(path, ignore_errors=True)
        lock.release(remove=False)
        removed.append(path)
    return removed
