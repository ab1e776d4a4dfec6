"""One run of the grid: train with periodic evaluation, keep the best checkpoint, test it, trace one episode.

The run works in a folder of its own and returns its files as bytes with its record, so the same code
serves a local process pool and a Ray cluster whose workers do not share the driver's disk.
"""

from __future__ import annotations

import io
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sb3_paramact.common.evaluation import BatchedPolicy, evaluate_episodes
from sb3_paramact.common.smoothness import caps_smoothness, mean_abs_delta
from sb3_paramact.common.wrappers import FiniteCheck, NonFiniteError, TerminalCut
from sb3_paramact.experiments.common.backends import RunOutput
from sb3_paramact.experiments.common.machine import library_versions, machine_info
from sb3_paramact.experiments.common.progress import StepReportCallback, StepReporter
from sb3_paramact.experiments.common.records import COMPARE_RECORD_KIND as RECORD_KIND
from sb3_paramact.experiments.common.records import make_record
from sb3_paramact.experiments.common.scratch import scratch_folder
from sb3_paramact.experiments.compare.field_outputs import (
    HPARAM_METRICS,
    MONITOR_FILE,
    evaluations_npz,
    log_hparams,
    zoo_files,
)
from sb3_paramact.experiments.compare.spec import RunSpec
from sb3_paramact.heads.policy import has_param_head
from sb3_paramact.zoo.building import build_callbacks, build_model
from sb3_paramact.zoo.settings import ALGO_CLASSES


class BestCheckpointCallback(BaseCallback):
    """Every ``spec.eval_freq`` steps, evaluate the deterministic policy and save it when it is the best so far.

    :param spec: The run (evaluation seeds, episode cap, env id)
    :param save_path: Where the best model is saved (``.zip``)
    """

    def __init__(self, spec: RunSpec, save_path: Path) -> None:
        super().__init__()
        self.spec = spec
        self.save_path = save_path
        self.curve: list[dict[str, float]] = []
        #: Each evaluation's episode rewards and lengths, for the run's ``evaluations.npz``.
        self.episode_rewards: list[list[float]] = []
        self.episode_lengths: list[list[int]] = []
        self.best_mean = -np.inf
        self.best_timestep = -1

    def _evaluate(self) -> None:
        results = evaluate_episodes(
            self.model,
            self.spec.env_id,
            self.spec.eval_seeds,
            max_steps=self.spec.max_steps,
            env_kwargs=self.spec.settings.get("env_kwargs"),
        )
        rewards = np.array([r.reward for r in results])
        mean = float(rewards.mean())
        if not math.isfinite(mean):
            raise NonFiniteError(
                f"training step {self.num_timesteps}: the checkpoint evaluation's mean reward is {mean}"
            )
        self.curve.append({"timestep": int(self.num_timesteps), "mean": mean, "std": float(rewards.std())})
        self.episode_rewards.append([float(r.reward) for r in results])
        self.episode_lengths.append([int(r.length) for r in results])
        self.logger.record("eval/mean_reward", mean)
        self.logger.record("eval/std_reward", float(rewards.std()))
        # As SB3's EvalCallback does: write now, at this step, not at the next episode-based dump.
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(self.num_timesteps)
        if mean > self.best_mean:
            self.best_mean, self.best_timestep = mean, int(self.num_timesteps)
            # The run's TensorBoard folder is a temporary one: a saved path to it would send a later
            # learn() on the loaded model (adapt, a user's fine-tuning) into a dead temp folder.
            self.model.save(self.save_path, exclude=["tensorboard_log"])

    def _on_training_start(self) -> None:
        self._evaluate()

    def _on_step(self) -> bool:
        if self.num_timesteps % self.spec.eval_freq == 0:
            self._evaluate()
        return True

    def _on_training_end(self) -> None:
        if not self.curve or self.curve[-1]["timestep"] != self.num_timesteps:
            self._evaluate()


def _episode_record(spec: RunSpec, index: int, result: Any, model: BaseAlgorithm) -> dict[str, Any]:
    """One test episode's row; smoothness is measured on the actions scaled to [-1, 1], as in the callback."""
    trial, episode = divmod(index, spec.episodes)
    scaled = model.policy.scale_action(result.actions)
    return {
        "trial": trial,
        "episode": episode,
        "test_seed": result.seed,
        "reward": result.reward,
        "length": result.length,
        "step_reward": result.reward / max(result.length, 1),
        "caps_sm": caps_smoothness(scaled),
        "mean_abs_delta": mean_abs_delta(scaled),
    }


def trace_episode(model: BaseAlgorithm, spec: RunSpec) -> dict[str, np.ndarray]:
    """Run test episode 0 again, recording observations, actions and (for a ParamTanh actor) ``k`` and ``x0``."""
    import gymnasium as gym

    env = gym.make(spec.env_id, **(spec.settings.get("env_kwargs") or {}))
    act = BatchedPolicy(model.policy)
    obs, _ = env.reset(seed=spec.test_seed(0, 0))
    observations, actions, rewards = [], [], []
    for _ in range(spec.max_steps):
        action = act(obs[None])[0]
        observations.append(obs)
        actions.append(action)
        obs, reward, terminated, truncated, _ = env.step(action)
        rewards.append(float(reward))
        if terminated or truncated:
            break
    env.close()
    trace: dict[str, np.ndarray] = {
        "observations": np.asarray(observations, np.float32),
        "actions": np.asarray(actions, np.float32),
        "rewards": np.asarray(rewards, np.float64),
    }
    actor: Any = model.policy.actor  # type: ignore[union-attr]
    if has_param_head(actor):
        with th.no_grad():
            obs_tensor, _ = model.policy.obs_to_tensor(trace["observations"])
            k, x0 = actor.activation_parameters(obs_tensor)
        trace["k"], trace["x0"] = k.cpu().numpy(), x0.cpu().numpy()
        trace["k_range"] = np.asarray(actor.k_range, np.float64)
    return trace


def training_env(spec: RunSpec, monitor_file: Path | None = None) -> VecEnv:
    """The env a run trains on, wrapped as SB3 wraps an env it is given (``Monitor``, ``DummyVecEnv``) and checked
    for NaN and infinity (:class:`~sb3_paramact.common.wrappers.FiniteCheck`: the run stops at the first one).

    With ``spec.train_episode_steps`` set, the env is made with that time limit in place of its own, so that a cut
    above the env's own limit applies too: a truncation, which SB3's replay buffer does not treat as terminal, or
    with ``spec.train_episode_cut == "terminal"`` a terminal state (:class:`TerminalCut`).

    :param spec: The run
    :param monitor_file: Where ``Monitor`` writes its CSV of the training episodes (None: nowhere)
    """
    import gymnasium as gym

    kwargs = dict(spec.settings.get("env_kwargs") or {})
    if spec.train_episode_steps is not None:
        kwargs["max_episode_steps"] = spec.train_episode_steps
    made = gym.make(spec.env_id, **kwargs)
    if spec.train_episode_steps is not None and spec.train_episode_cut == "terminal":
        made = TerminalCut(made, spec.train_episode_steps)
    env = Monitor(made, None if monitor_file is None else str(monitor_file))
    return FiniteCheck(DummyVecEnv([lambda: env]))


def _one_line(error: BaseException) -> str:
    return " ".join(f"{type(error).__name__}: {error}".split())


def check_run(spec: RunSpec, check_model: Callable[[BaseAlgorithm], None] | None = None) -> None:
    """Build ``spec``'s training env and model as its run will, step the env once, and train nothing.

    Meant for the grid, before any run starts, for every engine alike.

    :param spec: The run
    :param check_model: A further check of the built model (an engine's); its ``ValueError``/``TypeError`` passes
    :raises ValueError: naming the run's env, variant and what failed
    """
    where = f"{spec.env_id} {spec.variant} (seed {spec.seed})"
    try:
        model = build_model(spec.algo, training_env(spec), spec.settings, seed=spec.seed)
    except Exception as error:  # whatever SB3 or the env raises, the grid refuses in one line
        raise ValueError(f"{where}: the model cannot be built: {_one_line(error)}") from None
    env = model.get_env()
    assert env is not None
    try:
        env.reset()
        env.step(np.stack([model.action_space.sample()]))
    except Exception as error:
        kwargs = spec.settings.get("env_kwargs")
        raise ValueError(
            f"{where}: the training env (env_kwargs={kwargs!r}) fails its first step: {_one_line(error)}"
        ) from None
    finally:
        env.close()
    if check_model is not None:
        check_model(model)


def _read_tree(root: Path, prefix: str) -> dict[str, bytes]:
    return {
        f"{prefix}/{path.relative_to(root).as_posix()}": path.read_bytes()
        for path in sorted(root.rglob("*"))
        if path.is_file()
    }


@dataclass(frozen=True)
class CompareTask:
    """One run for a backend: its spec, and the command line and start of the invocation that ran it (kept in
    its record, for the report's compute log).

    :param spec: The run
    :param command: The driver's command line (workers see their own argv)
    :param invocation: When the driver's invocation started (UTC, ISO 8601)
    """

    spec: RunSpec
    command: str | None = None
    invocation: str | None = None

    @property
    def run_id(self) -> str:
        return self.spec.run_id

    @property
    def total_steps(self) -> int:
        return self.spec.n_timesteps


def execute_task(task: CompareTask, reporter: StepReporter) -> RunOutput:
    """Train, select, test and trace one run, reporting its steps to ``reporter``."""
    with scratch_folder() as tmp:
        return _execute(task.spec, tmp, reporter, task.command, task.invocation)


def finished_line(output: RunOutput) -> str:
    """The progress line of a finished run."""
    record = output.record or {}
    return (
        f"finished {output.run_id}: test reward {record.get('test_mean_reward', float('nan')):.1f} "
        f"(best checkpoint at step {record.get('best_timestep')})"
    )


def _execute(
    spec: RunSpec, work: Path, reporter: StepReporter, command: str | None, invocation: str | None = None
) -> RunOutput:
    start = time.time()
    run_id = spec.run_id
    env = training_env(spec, work / MONITOR_FILE)
    model = build_model(spec.algo, env, spec.settings, seed=spec.seed, tensorboard_log=str(work / "tb"))
    best_path = work / "best_model.zip"
    checkpoint = BestCheckpointCallback(spec, best_path)
    steps = StepReportCallback(reporter, spec.n_timesteps)
    callbacks = CallbackList([*build_callbacks(spec.settings), checkpoint, steps])
    model.learn(spec.n_timesteps, callback=callbacks, tb_log_name=run_id)
    train_seconds = time.time() - start
    return finish_run(spec, work, checkpoint, train_seconds, {"command": command, "invocation": invocation})


def finish_run(
    spec: RunSpec,
    work: Path,
    checkpoint: BestCheckpointCallback,
    train_seconds: float,
    extra: dict[str, Any],
) -> RunOutput:
    """Test and trace a trained run's best checkpoint and make its record and files.

    :param spec: The run
    :param work: Its folder: the checkpoint is ``checkpoint.save_path``, TensorBoard logs under ``tb``, the training
        env's ``Monitor`` file is :data:`~sb3_paramact.experiments.compare.field_outputs.MONITOR_FILE`
    :param checkpoint: The callback that selected the best checkpoint
    :param train_seconds: Seconds its training took (its share, for runs trained together); the record's
        ``total_seconds`` is that plus its own ``test_seconds``, so that runs trained together count once
    :param extra: More entries of the record's result (the command line, the engine)
    """
    run_id = spec.run_id
    test_start = time.time()
    best = ALGO_CLASSES[spec.algo].load(checkpoint.save_path, device="cpu")
    results = evaluate_episodes(
        best,
        spec.env_id,
        spec.test_seeds,
        max_steps=spec.max_steps,
        env_kwargs=spec.settings.get("env_kwargs"),
    )
    episodes = [_episode_record(spec, i, r, best) for i, r in enumerate(results)]
    trace = trace_episode(best, spec)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **trace)  # type: ignore[arg-type]
    files = {f"runs/{run_id}/trace.npz": buffer.getvalue()}
    curve_steps = [int(point["timestep"]) for point in checkpoint.curve]
    evaluations = evaluations_npz(curve_steps, checkpoint.episode_rewards, checkpoint.episode_lengths)
    files.update(zoo_files(spec, evaluations, work / MONITOR_FILE))
    # The model is an artifact: the results do not need it, and a checkout may leave large ones out of git.
    artifacts = {f"runs/{run_id}/best_model.zip": checkpoint.save_path.read_bytes()}
    test_seconds = time.time() - test_start
    test_mean = float(np.mean([e["reward"] for e in episodes]))
    metrics = dict(zip(HPARAM_METRICS, (test_mean, checkpoint.best_mean), strict=True))
    log_hparams(checkpoint.model, spec, metrics)
    result = {
        "policy_class": type(best.policy).__name__,
        "train_seconds": train_seconds,
        "test_seconds": test_seconds,
        "total_seconds": train_seconds + test_seconds,
        "curve": checkpoint.curve,
        "best_timestep": checkpoint.best_timestep,
        "best_eval_mean": checkpoint.best_mean,
        "test_mean_reward": test_mean,
        "episodes": episodes,
        "pid": os.getpid(),
        **extra,
    }
    record = make_record(
        RECORD_KIND, run_id, spec.to_dict(), result, files, library_versions(), machine_info(), artifacts
    )
    files.update(artifacts)
    # TensorBoard event files travel too, but the record does not vouch for them: they are logs, not results.
    if (work / "tb").is_dir():
        files.update(_read_tree(work / "tb", "tb"))
    return RunOutput(run_id, record, files)
