"""Ctrl-C while the ``sb3-paramact`` command is still importing torch and SB3: one line and exit 130.

The package's ``__init__`` runs before any code of the command, and its imports take a second or two. A
``KeyboardInterrupt`` raised inside them prints Python's traceback, or aborts inside a C++ extension's
import; so the command process exits itself instead. A library import (``import sb3_paramact``) is left
alone: only the command's own process gets the handler. Importing this module installs it (:func:`guard`),
so that the package imports it before anything heavy.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
import sys
import threading
from typing import Any

#: The console script's name, and the package as ``python -m`` runs it.
COMMAND_NAME = "sb3-paramact"
PACKAGE_NAME = "sb3_paramact"


def _is_command() -> bool:
    """Whether this process is the ``sb3-paramact`` command (the console script or ``python -m sb3_paramact``)."""
    script = os.path.basename(sys.argv[0]) if sys.argv else ""
    if os.path.splitext(script)[0] == COMMAND_NAME:
        return True
    original = list(getattr(sys, "orig_argv", []))
    return any(a == "-m" and b == PACKAGE_NAME for a, b in itertools.pairwise(original))


def _exit_interrupted(signum: int, frame: Any) -> None:
    with contextlib.suppress(OSError):  # a closed stderr must not keep the process alive
        print(f"{COMMAND_NAME}: interrupted while starting; nothing was done", file=sys.stderr, flush=True)
    os._exit(128 + signum)


def guard() -> None:
    """In the command's process, make Ctrl-C exit at once with one line until :func:`release` is called.

    A SIGINT that the parent ignores (a background job) stays ignored; off the main thread nothing changes.
    """
    on_main = threading.current_thread() is threading.main_thread()
    if on_main and _is_command() and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _exit_interrupted)


def release() -> None:
    """Give Ctrl-C back to Python (a ``KeyboardInterrupt``) where :func:`guard` took it; the commands handle it."""
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is _exit_interrupted:
        signal.signal(signal.SIGINT, signal.default_int_handler)


guard()
