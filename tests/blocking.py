"""Run Python in a fresh process where some packages cannot be imported, as on an install without an extra."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

_BLOCKER = """
import sys

class _Blocked:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {blocked!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
        return None

sys.meta_path.insert(0, _Blocked())
"""


def run_without(
    blocked: Sequence[str], code: str, cwd: Path | None = None, timeout: float = 300
) -> subprocess.CompletedProcess[str]:
    """Run ``code`` with ``python -c`` while the top-level packages ``blocked`` raise ``ModuleNotFoundError``."""
    script = _BLOCKER.format(blocked=set(blocked)) + code
    return subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=timeout, cwd=cwd
    )  # fmt: skip


def run_command_without(
    blocked: Sequence[str], argv: Sequence[str], cwd: Path | None = None, timeout: float = 300
) -> subprocess.CompletedProcess[str]:
    """Run ``sb3-paramact ARGV...`` (through :func:`sb3_paramact.cli.main`) without the packages ``blocked``."""
    code = f"from sb3_paramact.cli import main\nsys.exit(main({list(argv)!r}))\n"
    return run_without(blocked, code, cwd, timeout)
