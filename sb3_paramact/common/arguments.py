"""The argument parser every command uses: an error is one line on stderr that names the command's help."""

from __future__ import annotations

import argparse
from typing import NoReturn


def usage_error(prog: str, message: str) -> str:
    """``PROG: error: MESSAGE; see 'PROG --help'``: the one line a command prints for bad arguments."""
    return f"{prog}: error: {message}; see '{prog} --help'"


class CommandParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose errors are :func:`usage_error`'s one line (exit code 2), not the usage.

    The usage of a command with 20 options fills a screen above the one line that says what is wrong; ``--help``
    still prints it.
    """

    def error(self, message: str) -> NoReturn:
        """Print :func:`usage_error` for ``message`` on stderr and exit with code 2."""
        self.exit(2, usage_error(self.prog, message) + "\n")
