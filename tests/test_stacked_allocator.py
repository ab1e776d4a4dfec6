"""The engine's allocator setting: freed memory stays with the process, so large tensors stop faulting pages in."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

import pytest

from sb3_paramact.stacked import StackedEngine, engine
from sb3_paramact.stacked.allocator import on_glibc

glibc = pytest.mark.skipif(not on_glibc(), reason="the setting is glibc's malloc")

#: In a fresh process, after ``keep_freed_memory`` or not: whether a 24 MiB and a 64 MiB tensor (above glibc's
#: largest mmap threshold) are blocks of their own mapped from the system (glibc's ``mallinfo2().hblks``), and the
#: page faults per round of eight 1 MiB tensors made and freed (8 x 256 pages touched per round).
PROBE = """
import ctypes, json, resource, sys
import torch as th
from sb3_paramact.stacked.allocator import keep_freed_memory
if sys.argv[1] == "tuned":
    assert keep_freed_memory()
class Info(ctypes.Structure):
    names = "arena ordblks smblks hblks hblkhd usmblks fsmblks uordblks fordblks keepcost"
    _fields_ = [(name, ctypes.c_size_t) for name in names.split()]
mallinfo2 = ctypes.CDLL(None).mallinfo2
mallinfo2.restype = Info
before = mallinfo2().hblks
large = th.ones(6 * 2**18)
mapped = mallinfo2().hblks - before
del large
before = mallinfo2().hblks
huge = th.ones(16 * 2**20)
mapped_huge = mallinfo2().hblks - before
del huge
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(5):
    blocks = [th.ones(2**18) for _ in range(8)]
    del blocks
start = faults()
for _ in range(50):
    blocks = [th.ones(2**18) for _ in range(8)]
    del blocks
print(json.dumps({"mapped": mapped, "mapped_huge": mapped_huge, "faults": (faults() - start) / 50}))
"""


def _probe(mode: str) -> dict[str, float]:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])  # type: ignore[no-any-return]


@glibc
def test_large_blocks_come_from_the_heap_and_freed_ones_are_reused() -> None:
    default, tuned = _probe("default"), _probe("tuned")
    # glibc maps a block this large from the system (its threshold starts at 128 KiB and adapts only to blocks
    # freed before); kept, it comes from the heap
    assert default["mapped"] == 1 and tuned["mapped"] == 0
    # above the largest threshold glibc maps every block, unless mapping is off
    assert default["mapped_huge"] == 1 and tuned["mapped_huge"] == 0
    # Without the setting the faults depend on the heap's layout (2016 per round measured, 0 in another process
    # whose heap top was held by a later block); with it, freed memory is always reused.
    assert tuned["faults"] < 0.05 * 8 * 256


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
