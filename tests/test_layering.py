"""The package's dependencies point one way: each part imports only the parts below it."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "sb3_paramact"
#: Lowest first; a part may import the parts before it. ``tqc`` and ``caps`` build on ``sac`` and ``td3``, ``crossq``
#: on ``heads``, ``stacked`` (many seeds in one process) on ``td3``; ``algorithms``, the one table, on the families
#: and ``caps`` (sb3-contrib's by a ``module:Name`` string, which counts as an import here).
ORDER: tuple[str, ...] = (
    "_starting", "_moved", "heads", "td3", "sac", "tqc", "crossq", "common", "caps", "algorithms", "zoo", "export",
    "stacked", "experiments",
    "cli",
)  # fmt: skip
#: A string naming one of the package's modules (``"sb3_paramact.caps.tqc"``, ``"sb3_paramact.tqc.policies:X"``),
#: as ``importlib.import_module`` or a lazy table takes it.
_MODULE_STRING = re.compile(r"^sb3_paramact((?:\.[A-Za-z_]\w*)+)(?::\w+)?$")
#: ``_moved`` maps the 0.1.0/0.2.0 module paths to today's by string, for old files: it imports them only when an
#: old path is imported.
STRINGS_NOT_IMPORTS = {"_moved"}
#: Parts that import the package root: it registers the policy names, which loading a file needs, and holds the
#: version that a run's record and a Ray node's check name (``experiments``).
IMPORT_THE_ROOT = {"export", "experiments", "cli"}


def _part(path: Path) -> str:
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return parts[0]


def _imports(path: Path) -> set[str]:
    found: set[str] = set()
    read_strings = not path.is_relative_to(PACKAGE) or _part(path) not in STRINGS_NOT_IMPORTS
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        names = []
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "sb3_paramact":
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [alias.name for alias in node.names if alias.name.split(".")[0] == "sb3_paramact"]
        elif read_strings and isinstance(node, ast.Constant) and isinstance(node.value, str):
            match = _MODULE_STRING.match(node.value)
            if match and match.group(1).split(".")[1] in ORDER:
                names = [node.value.split(":")[0]]
        for name in names:
            dotted = name.split(".")
            found.add(dotted[1] if len(dotted) > 1 else "__init__")
    return found


MODULES = sorted(p for p in PACKAGE.rglob("*.py") if _part(p) in ORDER)


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_a_module_imports_only_the_parts_below_its_own(path: Path) -> None:
    part = _part(path)
    below = set(ORDER[: ORDER.index(part) + 1])
    allowed = below | ({"__init__"} if part in IMPORT_THE_ROOT else set())
    assert _imports(path) <= allowed, f"{part} may import {sorted(allowed)}"


def test_a_string_naming_a_module_counts_as_an_import(tmp_path: Path) -> None:
    module = tmp_path / "m.py"
    module.write_text('TABLE = {"x": "sb3_paramact.caps.tqc:CAPSTQC", "y": "sb3_paramact.experiments.stats"}\n')
    assert _imports(module) == {"caps", "experiments"}


def test_every_part_of_the_package_has_a_place_in_the_order() -> None:
    parts = {_part(p) for p in PACKAGE.rglob("*.py")} - {"__init__", "__main__"}
    assert parts == set(ORDER)
    flat = sorted(p.name for p in PACKAGE.glob("*.py"))
    # The rest is by concern.
    assert flat == ["__init__.py", "__main__.py", "_moved.py", "_starting.py", "algorithms.py", "cli.py"]


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _module_edges() -> dict[str, set[str]]:
    """Module -> the package's modules it imports anywhere in its text (function-level and TYPE_CHECKING too)."""
    paths = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    edges: dict[str, set[str]] = {}
    for name, path in paths.items():
        found: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "sb3_paramact":
                for alias in node.names:  # `from a.b import c` imports the module a.b.c where there is one
                    child = f"{node.module}.{alias.name}"
                    found.add(child if child in paths else node.module)
            elif isinstance(node, ast.Import):
                found |= {a.name for a in node.names if a.name.split(".")[0] == "sb3_paramact"}
        edges[name] = (found & paths.keys()) - {name}
    return edges


def _cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One circle of imports, as the modules along it, or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == 1:
                return [*path[path.index(nxt) :], nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        state[node] = 2
        path.pop()
        return None

    for start in sorted(edges):
        if start not in state and (found := visit(start)):
            return found
    return None


def test_the_cycle_finder_finds_a_circle() -> None:
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_no_module_imports_itself_through_others() -> None:
    assert _cycle(_module_edges()) is None
