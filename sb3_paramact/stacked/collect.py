"""SB3's ``collect_rollouts`` for N seeds at once, with one stacked forward pass for all their actions.

SB3's loop acts for one model at a time (``predict``: a forward pass of one observation); here the actions of
all seeds past their warm-up come from one pass of the stacked actor (SAC's: its Gaussians, each seed's sample
then drawn from its own stream as ``predict`` draws it), and everything after the forward pass is SB3's own
code per model: action scaling, exploration noise, ``env.step``, the callbacks (with the locals
that SB3's loop gives them), the info buffer, ``_store_transition``, progress, episode counting and the log
dumps, in SB3 2.x's order. ``StackedEngine(batched_actions=False)`` calls SB3's ``collect_rollouts`` instead.
With :class:`BatchedSteps` (TD3/DDPG, :mod:`~sb3_paramact.stacked.batched`), the scaling, the warm-up draw and the
store skip SB3's per-call overhead and give the same numbers; the noise, ``env.step`` and the callbacks stay per seed.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import TD3
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from sb3_paramact.stacked.batched import Sampler, explored, scaled_actions, store_transition
from sb3_paramact.stacked.modules import StackedModule, actor_forward
from sb3_paramact.stacked.streams import SeedStreams


def as_predicted(model: OffPolicyAlgorithm, action: np.ndarray) -> np.ndarray:
    """An actor's output for one observation as ``predict`` returns it: ``(1, *shape)`` in the action space's
    units (unscaled from [-1, 1], or clipped to the bounds for an actor without a squash), in the model's float32."""
    space = model.action_space
    assert isinstance(space, spaces.Box)
    action = action.reshape((-1, *space.shape))
    if model.policy.squash_output:
        return model.policy.unscale_action(action)  # type: ignore[no-any-return]
    return np.clip(action, space.low, space.high)  # type: ignore[no-any-return]


def stacked_actions(models: Sequence[TD3], actor: StackedModule, together: bool = False) -> np.ndarray:
    """Every model's deterministic action for its last observation, as ``predict`` returns it: ``(N, 1, *shape)``.

    :param together: Unscale all seeds' actions in one call of the first model's policy (for models whose
        scalings are elementwise and whose bounds are the same:
        :func:`~sb3_paramact.stacked.batched.batched_collection`); False: one call per model
    """
    obs = th.as_tensor(np.stack([m._last_obs for m in models]))  # type: ignore[misc]
    with th.no_grad():
        raw = actor_forward(actor.template, actor.params, obs).cpu().numpy()
    if together:
        return as_predicted(models[0], raw).reshape((len(models), 1, *raw.shape[2:]))
    return np.stack([as_predicted(model, action) for model, action in zip(models, raw, strict=True)])


def _policy_action(model: OffPolicyAlgorithm, unscaled: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``_sample_action`` after its ``predict``: scale to [-1, 1], add the exploration noise, unscale."""
    scaled = model.policy.scale_action(unscaled)
    if model.action_noise is not None:
        scaled = np.clip(scaled + model.action_noise(), -1, 1)
    return model.policy.unscale_action(scaled), scaled


class Rollout:
    """One model's ``collect_rollouts`` call, advanced a step at a time.

    :param model: The model
    :param callback: Its callback (as ``_setup_learn`` made it)
    :param log_interval: Episodes between two log dumps
    :param batched: Store with :func:`~sb3_paramact.stacked.batched.store_transition` (a model that
        :func:`~sb3_paramact.stacked.batched.batched_collection` accepts) instead of ``_store_transition``
    """

    def __init__(
        self, model: OffPolicyAlgorithm, callback: BaseCallback, log_interval: int | None, batched: bool = False
    ) -> None:
        self.model, self.callback, self.log_interval, self.batched = model, callback, log_interval, batched
        self.num_collected_steps = 0
        self.num_collected_episodes = 0
        self.continue_training = True
        callback.on_rollout_start()

    def act(self, unscaled: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """SB3's ``_sample_action`` with ``unscaled`` as the actor's action (None in the warm-up): (action, buffer
        action)."""
        model = self.model
        if unscaled is None:
            return model._sample_action(model.learning_starts, model.action_noise, model.n_envs)
        return _policy_action(model, unscaled)

    def step(self, actions: np.ndarray, buffer_actions: np.ndarray) -> bool:
        """One step of SB3's loop after ``_sample_action`` gave ``actions`` and ``buffer_actions``. False: stop
        training. A batched rollout stores with :func:`~sb3_paramact.stacked.batched.store_transition`."""
        model = self.model
        env, callback, replay_buffer, action_noise = model.env, self.callback, model.replay_buffer, model.action_noise
        assert env is not None and replay_buffer is not None
        new_obs, rewards, dones, infos = env.step(actions)
        model.num_timesteps += env.num_envs
        self.num_collected_steps += 1
        callback.update_locals(  # the locals SB3's collect_rollouts gives its callbacks at this point
            {
                "self": model,
                "env": env,
                "callback": callback,
                "train_freq": model.train_freq,
                "replay_buffer": replay_buffer,
                "action_noise": action_noise,
                "learning_starts": model.learning_starts,
                "log_interval": self.log_interval,
                "num_collected_steps": self.num_collected_steps,
                "num_collected_episodes": self.num_collected_episodes,
                "continue_training": self.continue_training,
                "actions": actions,
                "buffer_actions": buffer_actions,
                "new_obs": new_obs,
                "rewards": rewards,
                "dones": dones,
                "infos": infos,
            }
        )
        if not callback.on_step():
            self.continue_training = False
            return False
        model._update_info_buffer(infos, dones)
        if self.batched:
            store_transition(model, buffer_actions, new_obs, rewards, dones, infos)  # type: ignore[arg-type]
        else:
            model._store_transition(replay_buffer, buffer_actions, new_obs, rewards, dones, infos)  # type: ignore[arg-type]
        model._update_current_progress_remaining(model.num_timesteps, model._total_timesteps)
        model._on_step()
        for done in dones:
            if done:
                self.num_collected_episodes += 1
                model._episode_num += 1
                if action_noise is not None:
                    action_noise.reset()
                if self.log_interval is not None and model._episode_num % self.log_interval == 0:
                    model.dump_logs()
        return True

    def end(self) -> None:
        """The end of the rollout (not reached when a callback stopped training, as in SB3)."""
        self.callback.on_rollout_end()


#: One collection step's actions: one stacked pass over the models' last observations, whose result gives model
#: ``j``'s action as ``predict`` returns it; it is called in seed ``j``'s streams (SAC draws its noise there).
StepActions = Callable[[], Callable[[int], np.ndarray]]


@dataclass(frozen=True)
class BatchedSteps:
    """What batched collection (:mod:`~sb3_paramact.stacked.batched`) needs of a group of deterministic actors.

    :param predicted: Every model's action as ``predict`` returns it, ``(N, 1, *shape)``, from one stacked pass
    :param samplers: Each model's warm-up draw from its action space
        (:func:`~sb3_paramact.stacked.batched.warmup_sampler`)
    """

    predicted: Callable[[], np.ndarray]
    samplers: Sequence[Sampler]


def collect(
    models: Sequence[OffPolicyAlgorithm],
    seeds: Sequence[int],
    streams: SeedStreams,
    callbacks: Sequence[BaseCallback],
    step_actions: StepActions,
    log_interval: int | None,
    batched: BatchedSteps | None = None,
) -> set[int]:
    """One ``collect_rollouts`` (``train_freq`` steps) of every model; returns the seeds whose callback stopped.

    :param models: The models, in the stack's order
    :param seeds: Their indices in ``streams``
    :param streams: The seeds' random streams
    :param callbacks: Their callbacks
    :param step_actions: The actions of exactly these models (their group's ``step_actions``)
    :param log_interval: Episodes between two log dumps
    :param batched: Where given (models that :func:`~sb3_paramact.stacked.batched.batched_collection` accepts, with
        deterministic actors), the actions are scaled in one operation for all seeds, the warm-up draws and the
        stores skip SB3's per-call overhead; the same numbers. None: SB3's per-model code after the stacked pass
    """
    steps = models[0].train_freq.frequency  # type: ignore[union-attr]
    rollouts: list[Rollout | None] = [None] * len(models)
    stopped: set[int] = set()
    # A seed's rollout starts in its first step's block and ends in its last's: one stream swap per seed-step.
    for t in range(steps):
        # as in ``_sample_action``: past the warm-up, the action comes from the actor
        acting = [i not in stopped and m.num_timesteps >= m.learning_starts for m, i in zip(models, seeds, strict=True)]
        if batched is not None:
            scaled = scaled_actions(models[0], batched.predicted()) if any(acting) else None
        else:
            actions = step_actions() if any(acting) else None
        for j, (model, i, callback) in enumerate(zip(models, seeds, callbacks, strict=True)):
            if i in stopped:
                continue
            with streams.active(i):
                if t == 0:
                    rollouts[j] = Rollout(model, callback, log_interval, batched is not None)
                rollout = rollouts[j]
                assert rollout is not None
                if batched is None:
                    chosen = rollout.act(actions(j) if actions is not None and acting[j] else None)
                elif scaled is not None and acting[j]:
                    chosen = explored(model, scaled[j])
                else:  # the warm-up's uniform draw, after the rollout started as in SB3
                    chosen = explored(model, model.policy.scale_action(batched.samplers[j]()[np.newaxis]))
                if not rollout.step(*chosen):
                    stopped.add(i)
                elif t == steps - 1:
                    rollout.end()
    return stopped
