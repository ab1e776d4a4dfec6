"""The engine's allocator setting: freed memory stays with the process, so large tensors stop faulting pages in."""

from __future__ import annotations

import platform
import subprocess
import sys
from typing import Any

import pytest

from sb3_paramact.stacked import StackedEngine, engine

glibc = pytest.mark.skipif(
    platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="the setting is glibc's malloc"
)

#: Faults per round of eight 1 MiB tensors made and freed, in a fresh process, after ``keep_freed_memory`` or not.
PROBE = """
import resource, sys
import torch as th
from sb3_paramact.stacked.allocator import keep_freed_memory
if sys.argv[1] == "tuned":
    assert keep_freed_memory()
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(5):
    blocks = [th.ones(2**18) for _ in range(8)]
    del blocks
start = faults()
for _ in range(50):
    blocks = [th.ones(2**18) for _ in range(8)]
    del blocks
print((faults() - start) / 50)
"""


def _faults_per_round(mode: str) -> float:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True).stdout
    return float(out.strip().splitlines()[-1])


@glibc
def test_freed_blocks_are_reused_instead_of_faulted_in_again() -> None:
    default, tuned = _faults_per_round("default"), _faults_per_round("tuned")
    assert default > 200  # glibc hands 1 MiB blocks back and faults their 256 pages in again (measured 2016)
    assert tuned < 0.1 * default  # measured 0


def test_the_engine_sets_it_when_learning_starts_unless_told_not_to(monkeypatch: pytest.MonkeyPatch) -> None:
    from stable_baselines3 import DDPG

    calls: list[int] = []
    monkeypatch.setattr(engine, "keep_freed_memory", lambda: calls.append(1) or True)

    def make(seed: int) -> Any:
        return DDPG("MlpPolicy", "Pendulum-v1", seed=seed, learning_starts=10, policy_kwargs={"net_arch": [8]})

    StackedEngine.build(make, [0], tune_allocator=False).learn(20)
    assert calls == []
    StackedEngine.build(make, [0]).learn(20)
    assert calls == [1]
