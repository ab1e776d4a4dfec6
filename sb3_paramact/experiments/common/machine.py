"""What a run's result depends on besides its configuration: library versions and the machine."""

from __future__ import annotations

import os
import platform
import subprocess
from importlib import metadata
from typing import Any

#: Packages whose versions every record keeps.
VERSIONED_PACKAGES: tuple[str, ...] = (
    "sb3-paramact",
    "stable-baselines3",
    "sb3-contrib",
    "torch",
    "gymnasium",
    "numpy",
    "rl-zoo3",
)


def library_versions() -> dict[str, str]:
    """Versions of Python, of the packages that decide a run's result (``"not installed"`` if absent), and of
    the heads' parameter layout (its rounding differs from one layout to the next)."""
    import sb3_paramact

    versions = {"python": platform.python_version()}
    for name in VERSIONED_PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    # The code that runs, which on a Ray node is the driver's copy (its runtime_env), not what pip installed there.
    versions["sb3-paramact"] = sb3_paramact.__version__
    from sb3_paramact.heads.layers import ParamTanh  # here, as torch in machine_info: importing this module stays light

    versions["head-layout"] = str(ParamTanh._version)
    versions["sb3-paramact-commit"] = source_commit()
    return versions


def source_commit() -> str:
    """The git commit of the checkout this package is imported from (``+dirty`` with uncommitted changes),
    or ``"not a git checkout"`` for an installed wheel."""
    folder = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the package
    try:
        head = subprocess.run(
            ["git", "-C", folder, "rev-parse", "--show-toplevel", "HEAD"], capture_output=True, text=True, timeout=10
        )
        if head.returncode != 0:
            return "not a git checkout"
        top, commit = head.stdout.split()
        if os.path.realpath(top) != os.path.realpath(os.path.dirname(folder)):
            return "not a git checkout"
        dirty = subprocess.run(
            ["git", "-C", top, "status", "--porcelain", "--untracked-files=no", "--", "sb3_paramact", "hyperparams"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, ValueError, subprocess.SubprocessError):
        return "not a git checkout"
    return commit + ("+dirty" if dirty else "")


def cpu_model() -> str:
    """The processor's model name (from ``/proc/cpuinfo`` on Linux), else ``platform.processor()``."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            for line in handle:
                if line.startswith("model name"):
                    return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine_info() -> dict[str, Any]:
    """The machine a run ran on: results agree bit for bit only on the same processor and build."""
    import torch as th

    return {
        "hostname": platform.node(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "torch_threads": th.get_num_threads(),
        # The vector instruction set torch's kernels use: it decides the float rounding.
        "cpu_capability": th.backends.cpu.get_cpu_capability(),
        "cuda": th.cuda.is_available(),
    }
