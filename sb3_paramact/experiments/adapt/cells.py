"""``adapt``'s units of work, run on the shared backends: pre-training a model, then one cell per arm.

Phase one trains one model per variant and seed (unless ``--model`` gives it); phase two runs, for each
variant and seed, the ``baseline`` cell (reward before and right after the change, same weights),
one cell per fine-tuning arm (``head_only``, ``full``) and, with ``--control``, one per control arm (the same
fine-tuning on the unchanged actuator). A cell receives its model's bytes, so a Ray worker needs no shared disk.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, TextIO

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_paramact.common.evaluation import evaluate_episodes
from sb3_paramact.common.wrappers import ActuatorResponseWrapper
from sb3_paramact.experiments.adapt.adapt_config import CONTROL_ARMS, FINE_TUNING_ARMS, AdaptConfig
from sb3_paramact.experiments.common.backends import RunOutput
from sb3_paramact.experiments.common.machine import library_versions, machine_info
from sb3_paramact.experiments.common.progress import StepReportCallback, StepReporter
from sb3_paramact.experiments.common.records import Damage, RunStore, close, make_record, sha256
from sb3_paramact.experiments.common.scratch import scratch_folder
from sb3_paramact.heads.freezing import freeze_trunk, trainable_parameter_counts, trunk_state
from sb3_paramact.zoo.building import build_callbacks, build_model, make_action_noise
from sb3_paramact.zoo.settings import ALGO_CLASSES

ARMS: tuple[str, ...] = ("no_adaptation", *FINE_TUNING_ARMS)
PRETRAIN, CELL = "adapt-pretrain", "adapt-cell"
RECORD_FIELDS: dict[str, tuple[str, ...]] = {
    PRETRAIN: ("variant", "seed", "model_file", "train_seconds"),
    CELL: ("variant", "seed", "arm"),
}


def cell_consistency(record: dict[str, Any], root: Path) -> str | None:
    """What in a cell's record disagrees: each evaluation's mean and std with its episodes' rewards."""
    points = [("before", record.get("before")), ("after", record.get("after"))]
    points += [(f"curve step {p.get('step')}", p) for p in record.get("curve") or [] if isinstance(p, dict)]
    for name, point in points:
        if point is None:
            continue
        try:
            rewards = [float(value) for value in point["episodes"]]
            agree = close(point["mean"], float(np.mean(rewards))) and close(point["std"], float(np.std(rewards)))
        except (KeyError, TypeError, ValueError) as error:
            return f"its {name} evaluation lacks a number ({type(error).__name__}: {error})"
        if not agree:
            return f"its {name} mean {point['mean']!r} or std {point['std']!r} is not that of its episodes' rewards"
    return None


def open_store(out_dir: Path) -> RunStore:
    """The finished pre-trainings and cells of an ``adapt`` folder."""
    return RunStore(out_dir, RECORD_FIELDS, {CELL: cell_consistency})


def model_path(variant: str, seed: int) -> str:
    """Where a pre-trained model goes, relative to the output folder."""
    return f"models/{variant}__seed{seed}.zip"


@dataclass(frozen=True)
class PretrainTask:
    """Train the model of ``variant`` and ``seed`` with the registry's settings."""

    config: AdaptConfig
    variant: str
    seed: int

    @property
    def run_id(self) -> str:
        return f"pretrain__{self.variant}__seed{self.seed}"

    @property
    def total_steps(self) -> int:
        return int(self.config.settings[self.variant]["n_timesteps"])


@dataclass(frozen=True)
class CellTask:
    """One cell: ``arm`` is ``"baseline"`` or a fine-tuning arm; ``model`` is the bytes of the model to adapt."""

    config: AdaptConfig
    variant: str
    seed: int
    arm: str
    model: bytes
    model_file: str

    @property
    def run_id(self) -> str:
        return f"{self.variant}__seed{self.seed}__{self.arm}"

    @property
    def model_sha256(self) -> str:
        """The model's content, as the cell's record names it: another file at the same path is another input."""
        return sha256(self.model)

    @property
    def total_steps(self) -> int:
        return 1 if self.arm == "baseline" else self.config.adapt_steps


def _env(config: AdaptConfig, changed: bool) -> gym.Env:
    env = Monitor(gym.make(config.env, **(config.pretraining().get("env_kwargs") or {})))
    return ActuatorResponseWrapper(env, **config.response) if changed else env


def _evaluate(config: AdaptConfig, model: Any, changed: bool) -> dict[str, Any]:
    episodes = evaluate_episodes(
        model,
        config.env,
        list(config.eval_seeds),
        max_steps=config.max_steps,
        env_kwargs=config.pretraining().get("env_kwargs"),
        wrapper=partial(ActuatorResponseWrapper, **config.response) if changed else None,
    )
    values = [float(episode.reward) for episode in episodes]
    return {"mean": float(np.mean(values)), "std": float(np.std(values)), "episodes": values}


def _record(task: PretrainTask | CellTask, kind: str, result: dict[str, Any], files: dict[str, bytes]) -> RunOutput:
    keys = {"variant": task.variant, "seed": task.seed, "algo": task.config.algo, "env": task.config.env}
    if isinstance(task, CellTask):
        keys["model_sha256"] = task.model_sha256
    config = task.config.to_dict()
    record = make_record(kind, task.run_id, config, {**keys, **result}, files, library_versions(), machine_info())
    return RunOutput(task.run_id, record, files)


def set_aside_stale_cells(cells: list[CellTask], store: RunStore, stream: TextIO) -> list[str]:
    """Move aside each finished cell whose record names another model than the cell's, so that it is redone.

    A record from before records named their model (no ``model_sha256``) is kept, and said so on ``stream``.

    :param cells: The cells of this run, each with its model's bytes
    :param store: The folder's records
    :param stream: Where each decision is written
    :return: The run ids set aside
    """
    stale, unchecked = [], []
    for cell in cells:
        if not store.is_done(cell.run_id):
            continue
        recorded = store.load(cell.run_id).get("model_sha256")
        if recorded is None:
            unchecked.append(cell.run_id)
        elif recorded != cell.model_sha256:
            reason = (
                f"its model {cell.model_file} has changed since it ran "
                f"(sha256 {recorded[:12]}, now {cell.model_sha256[:12]})"
            )
            moved = store.quarantine(Damage(store.path(cell.run_id), reason))
            print(f"[adapt] stale cell {cell.run_id}: {reason}; record moved to {moved.name}, cell redone", file=stream)
            stale.append(cell.run_id)
    if unchecked:
        print(
            f"[adapt] {len(unchecked)} finished cells predate records that name their model by checksum: reused "
            f"without checking their model (remove their records in {store.records_dir} to redo them)",
            file=stream,
        )
    return stale


def execute_pretrain(task: PretrainTask, reporter: StepReporter) -> RunOutput:
    """Train one model; its file comes back as bytes."""
    config, settings = task.config, task.config.settings[task.variant]
    th.manual_seed(task.seed)
    env = DummyVecEnv([lambda: _env(config, changed=False) for _ in range(int(settings.get("n_envs", 1)))])
    with scratch_folder() as tmp:
        model = build_model(config.algo, env, settings, seed=task.seed)
        start = time.perf_counter()
        callbacks = CallbackList([*build_callbacks(settings), StepReportCallback(reporter, task.total_steps)])
        model.learn(settings["n_timesteps"], callback=callbacks)
        seconds = time.perf_counter() - start
        model.save(tmp / "model.zip")
        content = (tmp / "model.zip").read_bytes()
    relative = model_path(task.variant, task.seed)
    return _record(task, PRETRAIN, {"model_file": relative, "train_seconds": seconds}, {relative: content})


def execute_cell(task: CellTask, reporter: StepReporter) -> RunOutput:
    """Run one cell on a copy of its model."""
    with scratch_folder() as tmp:
        path = tmp / "model.zip"
        path.write_bytes(task.model)
        if task.arm == "baseline":
            model = ALGO_CLASSES[task.config.algo].load(path, device="cpu")
            before, after = _evaluate(task.config, model, False), _evaluate(task.config, model, True)
            return _record(task, CELL, {"arm": "baseline", "model_file": task.model_file, "before": before,
                                        "after": after}, {})  # fmt: skip
        return _record(task, CELL, _fine_tune(task, path, reporter), {})


def _fine_tune(task: CellTask, path: Path, reporter: StepReporter) -> dict[str, Any]:
    """Adapt with the task's arm (on the changed env; a control arm on the unchanged one), evaluating at
    ``config.eval_steps`` on the env it adapts on."""
    config = task.config
    changed = task.arm not in CONTROL_ARMS
    env = DummyVecEnv([lambda: _env(config, changed=changed)])
    settings = config.pretraining(task.variant)
    extra: dict[str, Any] = {
        "buffer_size": max(config.adapt_steps, 1),
        "learning_starts": config.adapt_learning_starts,
        # A model keeps the TensorBoard folder it was trained with (a compare run's was temporary);
        # adapting writes no TensorBoard logs, so none goes to that folder.
        "tensorboard_log": None,
    }
    if config.adapt_learning_rate is not None:
        extra["learning_rate"] = config.adapt_learning_rate  # load rebuilds the schedule every update reads
    if "noise_type" in settings:
        extra["action_noise"] = make_action_noise(settings["noise_type"], settings.get("noise_std"), env.action_space)
    model = ALGO_CLASSES[config.algo].load(path, env=env, device="cpu", **extra)
    model.set_random_seed(task.seed)
    th.manual_seed(task.seed)
    if CONTROL_ARMS.get(task.arm, task.arm) == "head_only":
        freeze_trunk(model)
    trunk = trunk_state(model.actor)
    counts = trainable_parameter_counts(model)
    start, done, curve = time.perf_counter(), 0, []
    evaluations, actor_start = set(config.eval_steps), _actor_parameters(model)
    for step in sorted(evaluations | ({config.critic_warmup} if config.critic_warmup else set())):
        with _actor_held(model, done < config.critic_warmup):
            callback = StepReportCallback(reporter, task.total_steps, offset=done)
            model.learn(step - done, reset_num_timesteps=done == 0, callback=callback)
        if step == config.critic_warmup and not all(map(th.equal, actor_start, _actor_parameters(model))):
            raise RuntimeError("the critic warm-up changed the actor's parameters; this is a bug")
        done = step
        if step in evaluations:
            curve.append({"step": step, **_evaluate(config, model, changed=changed)})
    trunk_unchanged = all(th.equal(trunk[name], value) for name, value in trunk_state(model.actor).items())
    if CONTROL_ARMS.get(task.arm, task.arm) == "head_only" and not trunk_unchanged:
        raise RuntimeError("head-only fine-tuning changed the actor's trunk; this is a bug")
    return {
        "arm": task.arm,
        "model_file": task.model_file,
        "curve": curve,
        "trainable_parameters": counts,
        "trunk_unchanged": trunk_unchanged,
        "wall_s": time.perf_counter() - start,
    }


def _actor_parameters(model: Any) -> list[th.Tensor]:
    return [value.detach().clone() for value in model.actor.parameters()]


@contextmanager
def _actor_held(model: Any, hold: bool) -> Iterator[None]:
    """While ``hold``, no actor parameter takes a gradient, so SB3's train step updates the critic only (and
    SAC's entropy coefficient; CrossQ's normalisation statistics still move)."""
    flags = [(value, value.requires_grad) for value in model.actor.parameters()] if hold else []
    for value, _ in flags:
        value.requires_grad_(False)
    try:
        yield
    finally:
        for value, flag in flags:
            value.requires_grad_(flag)
