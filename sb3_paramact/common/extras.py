"""The optional extras (``pip install 'sb3-paramact[EXTRA]'``): importing a module of one, with the pip line."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence
from types import ModuleType

EXTRA_OF_MODULE: dict[str, str] = {
    "Box2D": "box2d",
    "tensorboard": "tensorboard",
    "matplotlib": "tensorboard",
    "scipy": "experiments",
    "rl_zoo3": "zoo",
    "requests": "zoo",
    "seaborn": "zoo",
    "ray": "ray",
    "onnx": "export",
    "onnxscript": "export",
    "onnxruntime": "export",
    "sb3_contrib": "contrib",
    "mlflow": "tracking",
}
"""Top-level module -> the extra of ``pyproject.toml`` that installs it (scipy: also ``zoo``; tensorboard, matplotlib
and Box2D: also ``experiments``)."""


class MissingExtraError(ModuleNotFoundError):
    """A module of an optional extra is not installed; the message is one line ending in the pip command."""


def missing_extra_message(purpose: str, module: str, extra: str) -> str:
    """``<purpose> needs <module>: pip install 'sb3-paramact[<extra>]' (from a clone: pip install -e '.[<extra>]')``.

    The package is not on PyPI yet, so the line also says what works in a clone of the repository.
    """
    return f"{purpose} needs {module}: pip install 'sb3-paramact[{extra}]' (from a clone: pip install -e '.[{extra}]')"


def extra_error(error: ModuleNotFoundError, purpose: str) -> MissingExtraError | None:
    """The :class:`MissingExtraError` for ``error`` when it names a module of an extra, else None."""
    if isinstance(error, MissingExtraError):
        return error
    missing = (error.name or "").split(".")[0]
    extra = EXTRA_OF_MODULE.get(missing)
    return MissingExtraError(missing_extra_message(purpose, missing, extra), name=error.name) if extra else None


def report_missing_extra(prog: str, error: MissingExtraError) -> int:
    """Print ``PROG: error: <message>`` on stderr (one line); returns the exit code 2."""
    print(f"{prog}: error: {error}", file=sys.stderr)
    return 2


def require_extra(extra: str, modules: Sequence[str], purpose: str) -> None:
    """Import each of ``modules`` (see :func:`import_extra`), so that a missing extra stops a command at once."""
    for module in modules:
        import_extra(module, extra, purpose)


def import_extra(module: str, extra: str, purpose: str) -> ModuleType:
    """Import ``module``, which needs the optional ``extra``.

    :param module: Dotted module name
    :param extra: The extra that installs it (``experiments``, ``zoo``, ``contrib``, ...)
    :param purpose: What needs it, first in the message (``sb3-paramact zoo``, ``CAPSTQC``)
    :raises MissingExtraError: if it, or a module it imports, is not installed
    """
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as error:
        missing = (error.name or module).split(".")[0]
        raise MissingExtraError(missing_extra_message(purpose, missing, extra), name=error.name) from error


def require_env(env_id: str) -> None:
    """Import the module of gymnasium env ``env_id``'s entry point, so that a missing dependency of the env
    (Box2D for LunarLander and BipedalWalker: the ``box2d`` extra) stops a command at once.

    Ids gymnasium does not know, and entry points given as callables, are left to the command.

    :raises MissingExtraError: if the env's module needs a package that is not installed
    """
    import gymnasium as gym

    try:
        entry_point = gym.spec(env_id).entry_point
    except gym.error.Error:
        return
    if not isinstance(entry_point, str):
        return
    try:
        importlib.import_module(entry_point.split(":")[0])
    except gym.error.DependencyNotInstalled as error:
        cause = error.__cause__
        missing = extra_error(cause, env_id) if isinstance(cause, ModuleNotFoundError) else None
        raise missing or MissingExtraError(f"{env_id}: {error}") from error
