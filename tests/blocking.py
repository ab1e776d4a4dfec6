"""Run Python in a fresh process where some packages cannot be imported, as on an install without an extra."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

# None in sys.modules: ``import`` raises ModuleNotFoundError naming the package, and
# importlib.util.find_spec answers None, as for a package that is not installed
_BLOCKER = """
import sys

for _name in {blocked!r}:
    sys.modules[_name] = None
"""


def run_without(
    blocked: Sequence[str], code: str, cwd: Path | None = None, timeout: float = 300
) -> subprocess.CompletedProcess[str]:
    """Run ``code`` with ``python -c`` while the top-level packages ``blocked`` raise ``ModuleNotFoundError``."""
    script = _BLOCKER.format(blocked=sorted(blocked)) + code
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg", "PYTHONWARNINGS": "ignore"}
    return subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=timeout, cwd=cwd, env=env
    )  # fmt: skip


def run_command_without(
    blocked: Sequence[str], argv: Sequence[str], cwd: Path | None = None, timeout: float = 300
) -> subprocess.CompletedProcess[str]:
    """Run ``sb3-paramact ARGV...`` (through :func:`sb3_paramact.cli.main`) without the packages ``blocked``."""
    code = f"from sb3_paramact.cli import main\nsys.exit(main({list(argv)!r}))\n"
    return run_without(blocked, code, cwd, timeout)
