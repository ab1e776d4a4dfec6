"""Many seeds in one process: N TD3/DDPG, SAC, TQC or CrossQ models trained together, each equal to its own ``learn``.

:class:`StackedEngine` runs SB3's collection per seed and one update over the seeds' stacked parameters
(:class:`StackedTD3`, :class:`StackedSAC`, and ``StackedTQC`` and ``StackedCrossQ``, imported on first use as they
need sb3-contrib);
each seed keeps its own random streams, environment, buffer and callbacks, and its model is an ordinary SB3 model
throughout. ``docs/stacked-seeds.md`` says how far it stays
equal to SB3 and how fast it is.
"""

from typing import Any

from sb3_paramact.stacked.engine import ENGINE_NAME, StackedEngine
from sb3_paramact.stacked.groups import check_stackable
from sb3_paramact.stacked.modules import NotStackable, StackedModule
from sb3_paramact.stacked.sac_update import StackedSAC
from sb3_paramact.stacked.streams import SeedStreams
from sb3_paramact.stacked.update import StackedTD3

__all__ = [
    "ENGINE_NAME",
    "NotStackable",
    "SeedStreams",
    "StackedEngine",
    "StackedModule",
    "StackedSAC",
    "StackedTD3",
    "check_stackable",
]


def __getattr__(name: str) -> Any:
    if name == "StackedTQC":  # sb3-contrib is an optional extra
        from sb3_paramact.stacked.tqc_update import StackedTQC

        return StackedTQC
    if name == "StackedCrossQ":
        from sb3_paramact.stacked.crossq_update import StackedCrossQ

        return StackedCrossQ
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
