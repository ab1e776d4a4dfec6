"""The runs of one cell (every seed of an env, algorithm and variant) trained together by the stacked engine.

``compare --engine stacked`` hands each worker a :class:`StackedTask`: the cell's runs still to do. They train
in one :class:`~sb3_paramact.stacked.StackedEngine`, each with the callbacks of an ordinary run (best checkpoint,
progress, the registry's), and each is then tested, traced and recorded as an ordinary run is
(:func:`~sb3_paramact.experiments.compare.worker.finish_run`); its record names the engine and the group.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from stable_baselines3.common.callbacks import CallbackList

from sb3_paramact.experiments.common.backends import RunOutput
from sb3_paramact.experiments.common.progress import StepReportCallback, StepReporter
from sb3_paramact.experiments.common.scratch import scratch_folder
from sb3_paramact.experiments.compare.field_outputs import MONITOR_FILE
from sb3_paramact.experiments.compare.spec import RunSpec
from sb3_paramact.experiments.compare.worker import (
    BestCheckpointCallback,
    CompareTask,
    check_run,
    finish_run,
    training_env,
)
from sb3_paramact.stacked import ENGINE_NAME, StackedEngine, check_stackable
from sb3_paramact.zoo.building import build_callbacks, build_model

#: The algorithms the stacked engine trains.
STACKED_ALGOS: tuple[str, ...] = ("ddpg", "td3", "sac", "tqc", "crossq")


@dataclass(frozen=True)
class StackedTask:
    """The runs of one cell to train together (a backend's group task): its id and progress are the first run's.

    :param members: The runs, all of one cell (:attr:`RunSpec.cell`)
    """

    members: tuple[CompareTask, ...]

    @property
    def run_id(self) -> str:
        return self.members[0].run_id

    @property
    def total_steps(self) -> int:
        return self.members[0].total_steps

    def of(self, members: Sequence[CompareTask]) -> StackedTask:
        return StackedTask(tuple(members))


def group_cells(tasks: list[CompareTask]) -> list[StackedTask]:
    """The tasks of each cell as one :class:`StackedTask`, cells in the order of their first task."""
    cells: dict[str, list[CompareTask]] = {}
    for task in tasks:
        cells.setdefault(task.spec.cell, []).append(task)
    return [StackedTask(tuple(members)) for members in cells.values()]


def check_stacked_cell(spec: RunSpec) -> None:
    """Refuse, naming why, a cell that the stacked engine cannot train (its algorithm, policy or settings).

    :raises ValueError: with the engine's own reason
    """
    if spec.algo not in STACKED_ALGOS:
        raise ValueError(
            f"--engine {ENGINE_NAME} trains {list(STACKED_ALGOS)}, not {spec.algo!r} (variant {spec.variant!r})"
        )
    check_run(spec, lambda model: _check_stackable(spec, model))


def _check_stackable(spec: RunSpec, model: Any) -> None:
    try:
        check_stackable(model)
    except (TypeError, ValueError) as error:
        raise ValueError(f"--engine {ENGINE_NAME}: {spec.env_id} {spec.variant}: {error}") from None


def execute_stacked(task: StackedTask | CompareTask, reporter: StepReporter) -> RunOutput:
    """Train the task's runs together, then test and record each; a lone run is a group of one."""
    members = task.members if isinstance(task, StackedTask) else (task,)
    specs = [member.spec for member in members]
    by_seed = {spec.seed: spec for spec in specs}
    with scratch_folder() as work:
        folders = {spec.run_id: work / spec.run_id for spec in specs}
        for folder in folders.values():
            folder.mkdir()
        start = time.time()

        def make(seed: int) -> Any:
            spec = by_seed[seed]
            tb = str(folders[spec.run_id] / "tb")
            env = training_env(spec, folders[spec.run_id] / MONITOR_FILE)
            return build_model(spec.algo, env, spec.settings, seed=seed, tensorboard_log=tb)

        engine = StackedEngine.build(make, list(by_seed))
        checkpoints = [BestCheckpointCallback(spec, folders[spec.run_id] / "best_model.zip") for spec in specs]
        callbacks = [
            CallbackList(
                [
                    *build_callbacks(spec.settings),
                    checkpoint,
                    StepReportCallback(StepReporter(reporter.sink, spec.run_id), spec.n_timesteps),
                ]
            )
            for spec, checkpoint in zip(specs, checkpoints, strict=True)
        ]
        engine.learn(specs[0].n_timesteps, callbacks, tb_log_name=[spec.run_id for spec in specs])
        seconds = time.time() - start
        group = {"name": ENGINE_NAME, "seeds": [spec.seed for spec in specs], "train_seconds": seconds}
        parts = [
            finish_run(
                spec,
                folders[spec.run_id],
                checkpoint,
                seconds / len(specs),  # each run's share of the group's core time
                {"command": member.command, "invocation": member.invocation, "engine": group},
            )
            for spec, checkpoint, member in zip(specs, checkpoints, members, strict=True)
        ]
    return RunOutput(task.run_id, None, parts=parts)
