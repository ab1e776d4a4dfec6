"""Shared test settings: one torch thread, so that tests are reproducible and do not oversubscribe."""

import inspect
import os
from collections.abc import Iterator

import pytest
import torch as th

th.set_num_threads(1)


@pytest.fixture(autouse=True, scope="session")
def _sb3_log_folder(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Keep SB3's log folder inside pytest's temporary directory.

    SB3 creates an empty ``SB3-<date>`` folder in the system's temporary directory for every ``learn()``
    that has no log folder (``stable_baselines3.common.logger.configure``); ``SB3_LOGDIR`` redirects it.
    """
    previous = os.environ.get("SB3_LOGDIR")
    os.environ["SB3_LOGDIR"] = str(tmp_path_factory.mktemp("sb3-logs"))
    yield
    if previous is None:
        os.environ.pop("SB3_LOGDIR", None)
    else:
        os.environ["SB3_LOGDIR"] = previous


#: Modules whose tests run commands end to end (a grid, the rl-zoo3 CLI, the documents' blocks): slow as a whole.
END_TO_END_MODULES = frozenset(
    {"test_adapt", "test_compare", "test_interruptions", "test_zoo_cli", "test_caps_zoo", "test_docs", "test_examples"}
)
#: What a test's own code calls when it starts another Python process.
_SUBPROCESS_CALLS = ("subprocess.", "run_cli(", "run_without(", "run_command_without(", "sys.executable")


def _starts_a_process(item: pytest.Item) -> bool:
    function = getattr(item, "function", None)
    try:
        source = inspect.getsource(function) if function is not None else ""
    except (OSError, TypeError):
        return False
    return any(call in source for call in _SUBPROCESS_CALLS)


def _uses_a_module_fixture(item: pytest.Item) -> bool:
    """Whether the test uses a fixture made once per module (a trained model, a finished grid)."""
    info = getattr(item, "_fixtureinfo", None)
    return info is not None and any(defs[-1].scope == "module" for defs in info.name2fixturedefs.values() if defs)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark ``slow`` every end-to-end test and every test that starts a process (``-m "not slow"`` leaves them out).

    Under pytest-xdist (``--dist loadgroup``), the tests of a module that share a module fixture run in one worker,
    so that the fixture is made once, not once per worker; a test's own ``xdist_group`` comes first.
    """
    for item in items:
        module = getattr(item, "module", None)
        if (module is not None and module.__name__.rsplit(".", 1)[-1] in END_TO_END_MODULES) or _starts_a_process(item):
            item.add_marker(pytest.mark.slow)
        if module is not None and item.get_closest_marker("xdist_group") is None and _uses_a_module_fixture(item):
            item.add_marker(pytest.mark.xdist_group(module.__name__))
