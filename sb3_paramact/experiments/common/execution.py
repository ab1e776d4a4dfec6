"""What a worker runs and hands back: :class:`RunOutput`, and :func:`safe_execute`, which never raises.

Both the backends (:mod:`~.backends`) and the local pool's workers (:mod:`~.pool`) use it; it imports neither.
"""

from __future__ import annotations

import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from sb3_paramact.experiments.common.progress import StepReporter, StepSink


@dataclass
class RunOutput:
    """What a finished (or failed) task hands back to the driver.

    :param run_id: The task's id
    :param record: Its record (:func:`~sb3_paramact.experiments.common.records.make_record`); None if it failed
    :param files: Relative path -> content, written under the output folder before the record
    :param error: The traceback of a failed task
    """

    run_id: str
    record: dict[str, Any] | None
    files: dict[str, bytes] = field(default_factory=dict)
    error: str | None = None
    #: A group task's outputs, one per member (then this output's own record and files are empty).
    parts: list[RunOutput] = field(default_factory=list)


Execute = Callable[[Any, StepReporter], RunOutput]


def safe_execute(execute: Execute, task: Any, sink: StepSink | None) -> RunOutput:
    """Run ``execute`` in a worker with one torch thread; a failure comes back as ``RunOutput.error``."""
    import torch as th

    th.set_num_threads(1)
    try:
        return execute(task, StepReporter(sink, task.run_id))
    except Exception:  # a group's failure is each member's: the driver's schedule knows the members
        return RunOutput(task.run_id, None, error=traceback.format_exc())
