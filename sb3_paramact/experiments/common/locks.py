"""Exclusive locks on files that the operating system drops when their holder dies, however it dies.

A lock is an open file with ``flock`` (``msvcrt.locking`` on Windows) on it, so a process killed with
SIGKILL holds nothing: whoever tries next gets it, which is the proof that the holder is gone. The file
holds a note naming its holder (pid, host, command) for messages.
"""

from __future__ import annotations

import contextlib
import os
import socket
import sys
from collections.abc import Iterator
from pathlib import Path

from sb3_paramact.common.atomic import WriteFailed

if sys.platform == "win32":  # pragma: no cover - exercised on Windows only
    import msvcrt

    def _lock(fd: int, wait: bool) -> bool:
        try:
            msvcrt.locking(fd, msvcrt.LK_LOCK if wait else msvcrt.LK_NBLCK, 1)
        except OSError:
            return False
        return True

else:
    import fcntl

    def _lock(fd: int, wait: bool) -> bool:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        return True


def owner_note() -> str:
    """``pid N on HOST: COMMAND``, what a lock says about this process."""
    return f"pid {os.getpid()} on {socket.gethostname()}: {' '.join(sys.argv)}"


class FileLock:
    """An exclusive lock held through an open file (see :func:`try_lock`).

    :param path: The lock file
    :param fd: Its open descriptor, locked
    """

    def __init__(self, path: Path, fd: int) -> None:
        self.path, self.fd = path, fd

    def release(self, remove: bool = True) -> None:
        """Drop the lock; with ``remove`` delete the file first, while it is still held."""
        if self.fd < 0:
            return
        if remove:
            # Windows cannot delete an open file; the lock still goes with the descriptor.
            with contextlib.suppress(OSError):
                self.path.unlink(missing_ok=True)
        os.close(self.fd)
        self.fd = -1


def _acquire(path: Path, note: str, wait: bool) -> FileLock | None:
    """Take the lock, or raise :class:`WriteFailed` naming the folder, with no lock file of ours left behind."""
    fd, held = -1, False
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            if not _lock(fd, wait):
                os.close(fd)
                return None
            held = True
            # The holder may have released (and deleted) the file between our open and our lock: then this
            # lock is on a file nobody else will open, and we start again on the file now at ``path``.
            try:
                same = os.stat(path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
            fd, held = -1, False
        if note and sys.platform != "win32":
            os.ftruncate(fd, 0)
            os.pwrite(fd, note.encode("utf-8"), 0)
        return FileLock(path, fd)
    except OSError as error:
        if held:  # ours alone, so ours to remove: a half-written note must not outlive us
            with contextlib.suppress(OSError):
                path.unlink(missing_ok=True)
        if fd >= 0:
            os.close(fd)
        reason = f"{error.strerror or error} (taking the lock {path.name})"
        raise WriteFailed(error.errno or 0, reason, str(path.parent)) from error


def try_lock(path: Path, note: str = "") -> FileLock | None:
    """Take the lock on ``path`` (creating the file) without waiting; None if another process holds it.

    :param path: The lock file
    :param note: Written into the file for others to read (:func:`holder`)
    :raises WriteFailed: naming the lock's folder, if the file cannot be made or written (a full disk)
    """
    return _acquire(Path(path), note, wait=False)


def wait_lock(path: Path, note: str = "") -> FileLock:
    """Take the lock on ``path``, waiting as long as another process holds it (see :func:`try_lock`)."""
    lock = _acquire(Path(path), note, wait=True)
    assert lock is not None
    return lock


@contextlib.contextmanager
def holding(path: Path) -> Iterator[None]:
    """Hold the lock on ``path`` while the block runs, waiting for it first (e.g. to write a set of files)."""
    lock = wait_lock(path, owner_note())
    try:
        yield
    finally:
        lock.release()


def holder(path: Path) -> str:
    """The note in a lock file ("another process" when it has none or cannot be read)."""
    try:
        text = Path(path).read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError):
        text = ""
    return text or "another process"
