"""Shared test settings: one torch thread, so that tests are reproducible and do not oversubscribe."""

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
