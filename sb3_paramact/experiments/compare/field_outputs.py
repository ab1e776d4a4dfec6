"""The files of a ``compare`` run that other tools read: rl-zoo3's run folder and TensorBoard's HParams.

A run's rl-zoo3 folder is ``zoo/<variant>/<algo>/<run_id>/`` in the output folder (the run id starts with the env
id), so that each variant is one of rl-zoo3's experiment folders and its seeds are that folder's trials. It holds
``evaluations.npz`` (the arrays of SB3's ``EvalCallback``) and ``0.monitor.csv`` (SB3's ``Monitor`` file of the
training episodes).
"""

from __future__ import annotations

import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.logger import HParam

from sb3_paramact.experiments.compare.spec import RunSpec

#: The folder of the output folder that holds the runs in rl-zoo3's layout.
ZOO_FOLDER = "zoo"
#: SB3's ``EvalCallback`` file name (``log_path``), which ``rl_zoo3.plots.all_plots`` reads.
EVALUATIONS_FILE = "evaluations.npz"
#: The ``Monitor`` file of a run's training env (rank 0, as rl-zoo3 names it), which ``plot_train`` reads.
MONITOR_FILE = "0.monitor.csv"
#: The metrics beside a run's settings in TensorBoard's HParams tab (logged as scalars too, as the tab needs).
HPARAM_METRICS: tuple[str, ...] = ("test/mean_reward", "eval/best_mean_reward")


def zoo_run_folder(spec: RunSpec) -> str:
    """The run's folder in rl-zoo3's layout, relative to the output folder."""
    return f"{ZOO_FOLDER}/{spec.variant}/{spec.algo}/{spec.run_id}"


def evaluations_npz(
    timesteps: Sequence[int], rewards: Sequence[Sequence[float]], lengths: Sequence[Sequence[int]]
) -> bytes:
    """The bytes of an ``evaluations.npz`` as SB3's ``EvalCallback`` writes it.

    :param timesteps: The step of each evaluation
    :param rewards: Each evaluation's episode rewards (``results``: n_evaluations x n_episodes)
    :param lengths: Each evaluation's episode lengths (``ep_lengths``, the same shape)
    """
    buffer = io.BytesIO()
    np.savez(
        buffer,
        timesteps=np.asarray(timesteps, dtype=np.int64),
        results=np.asarray(rewards, dtype=np.float64),
        ep_lengths=np.asarray(lengths, dtype=np.int64),
    )
    return buffer.getvalue()


def zoo_files(spec: RunSpec, evaluations: bytes, monitor_file: Path) -> dict[str, bytes]:
    """The run's files in rl-zoo3's layout (relative path -> content); the monitor file only if the env wrote one."""
    folder = zoo_run_folder(spec)
    files = {f"{folder}/{EVALUATIONS_FILE}": evaluations}
    if monitor_file.is_file():
        files[f"{folder}/{MONITOR_FILE}"] = monitor_file.read_bytes()
    return files


def _hparam_value(value: Any) -> int | float | str | bool:
    if isinstance(value, bool | int | float | str):
        return value
    return json.dumps(value, sort_keys=True, default=str)


def hparam_values(spec: RunSpec) -> dict[str, int | float | str | bool]:
    """The run's settings as HParams: its grid fields and settings entries, a non-scalar one as JSON text."""
    config = {key: value for key, value in spec.to_dict().items() if key != "settings"}
    config.setdefault("engine", spec.engine)
    return {key: _hparam_value(value) for key, value in {**config, **spec.settings}.items()}


def log_hparams(model: BaseAlgorithm, spec: RunSpec, metrics: dict[str, float]) -> None:
    """Write the run's settings and ``metrics`` (:data:`HPARAM_METRICS`) to its TensorBoard log, at its last step.

    :param model: The trained model, whose logger writes the run's TensorBoard log
    :param spec: The run
    :param metrics: Metric name -> value
    """
    logger = model.logger
    for name, value in metrics.items():
        logger.record(name, value)
    logger.record("hparams", HParam(hparam_values(spec), dict(metrics)), exclude=("stdout", "log", "json", "csv"))
    logger.dump(model.num_timesteps)
