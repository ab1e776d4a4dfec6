"""The optional extras (``pip install 'sb3-paramact[EXTRA]'``): importing a module of one, with the pip line."""

from __future__ import annotations

import importlib
from types import ModuleType


class MissingExtraError(ModuleNotFoundError):
    """A module of an optional extra is not installed; the message is one line ending in the pip command."""


def missing_extra_message(purpose: str, module: str, extra: str) -> str:
    """``<purpose> needs <module>: pip install 'sb3-paramact[<extra>]'``."""
    return f"{purpose} needs {module}: pip install 'sb3-paramact[{extra}]'"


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
