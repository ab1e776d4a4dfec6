"""One docstring style across the package: SB3's reST fields (``:param x:``), no Google or numpy sections."""

from __future__ import annotations

import ast
import re
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "sb3_paramact"
#: A Google-style section header (``Args:`` on its own line) or a numpy-style one (``Parameters`` over dashes).
OTHER_STYLES = re.compile(
    r"^\s*(Args|Arguments|Returns|Yields|Raises|Attributes|Shape|Example|Examples):\s*$"
    r"|^\s*(Parameters|Returns|Raises|Attributes)\s*\n\s*-{3,}\s*$",
    re.M,
)


def _docstrings(path: Path) -> list[tuple[int, str]]:
    kinds = (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, kinds) and (text := ast.get_docstring(node, clean=False)):
            found.append((getattr(node, "lineno", 1), text))
    return found


def test_the_style_check_sees_a_google_and_a_numpy_section() -> None:
    assert OTHER_STYLES.search("Do a thing.\n\n    Args:\n        x: the thing\n")
    assert OTHER_STYLES.search("Do a thing.\n\n    Parameters\n    ----------\n    x : int\n")
    assert not OTHER_STYLES.search("Do a thing.\n\n    :param x: The thing\n    :return: What it made\n")


def test_every_docstring_uses_param_fields() -> None:
    offenders = [
        f"{path.relative_to(PACKAGE)}:{line}"
        for path in sorted(PACKAGE.rglob("*.py"))
        for line, text in _docstrings(path)
        if OTHER_STYLES.search(text)
    ]
    assert not offenders, f"use ':param x:' fields as SB3 does, not Google or numpy sections: {offenders}"
