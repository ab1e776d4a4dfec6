"""Train N seeds of one TD3/DDPG/SAC/TQC/CrossQ setting together: SB3's own collection per seed, one stacked update.

Each seed is an ordinary SB3 model with its own environment, replay buffer, action noise, logger and callbacks,
built as SB3 builds it (``seed=s``). :class:`StackedEngine` runs SB3's ``learn`` loop for all of them at once:
each model collects its ``train_freq`` steps with SB3's ``collect_rollouts`` (its callbacks run there, so they
evaluate, log and save as they do under ``learn``), then one stacked update of their algorithm
(:mod:`~sb3_paramact.stacked.groups`: TD3's, SAC's, TQC's or CrossQ's) trains every seed, and the new weights go
back into the models. Every piece of work of seed ``s`` runs with seed ``s``'s global random streams
(:class:`~sb3_paramact.stacked.streams.SeedStreams`).

Callbacks may read, change and save the models, as under ``learn``: the update starts from the models' weights
and ``requires_grad`` flags (a lock schedule) and writes its results back into them. The actions of a rollout of
several steps (``train_freq`` > 1) come from the weights at its start.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.type_aliases import MaybeCallback

from sb3_paramact.stacked.allocator import keep_freed_memory
from sb3_paramact.stacked.batched import Sampler, batched_collection, warmup_sampler
from sb3_paramact.stacked.collect import BatchedSteps, collect
from sb3_paramact.stacked.groups import check_models, make_group
from sb3_paramact.stacked.streams import SeedStreams
from sb3_paramact.stacked.update import StackedGroup

#: The name of this engine in ``compare``'s records; SB3's one-seed-per-process training is ``"sb3"``.
ENGINE_NAME = "stacked"


class StackedEngine:
    """N TD3/DDPG, SAC, TQC or CrossQ models that train together; each ends as ``learn`` leaves it, up to rounding.

    Make one with :meth:`build`, which builds each model and keeps the random streams its seeding left (building
    the next model reseeds the global generators, so models built elsewhere have lost theirs).

    :param models: The models, in seed order
    :param streams: Their random streams, ``streams`` index ``i`` for ``models[i]``
    :param batched_actions: Act for all seeds with one pass of the stacked actor
        (:mod:`~sb3_paramact.stacked.collect`); False runs SB3's own ``collect_rollouts`` per model
    :param batched_collection: With ``batched_actions``, and for TD3/DDPG models that
        :func:`~sb3_paramact.stacked.batched.batched_collection` accepts: scale all seeds' actions in one operation,
        draw the warm-up and store the transitions without SB3's per-call overhead (the same numbers). False, or
        other models: SB3's per-model code after the stacked pass
    :param tune_allocator: Let the process keep the memory it frees (glibc's malloc thresholds, process-wide:
        :func:`~sb3_paramact.stacked.allocator.keep_freed_memory`) when :meth:`learn` starts; the same numbers,
        fewer page faults. False leaves the C library's allocator as it is
    """

    def __init__(
        self,
        models: Sequence[OffPolicyAlgorithm],
        streams: SeedStreams,
        batched_actions: bool = True,
        tune_allocator: bool = True,
        batched_collection: bool = True,
    ) -> None:
        check_models(models)
        if len(streams) != len(models):
            raise ValueError(f"streams holds {len(streams)} seeds for {len(models)} models")
        self.models = list(models)
        self.streams = streams
        self.batched_actions = batched_actions
        self.tune_allocator = tune_allocator
        self.batched_collection = batched_collection
        self._batched_for: StackedGroup | None = None
        self._batched_steps: BatchedSteps | None = None

    @classmethod
    def build(
        cls,
        make_model: Callable[[int], OffPolicyAlgorithm],
        seeds: Sequence[int],
        batched_actions: bool = True,
        tune_allocator: bool = True,
        batched_collection: bool = True,
    ) -> StackedEngine:
        """Build ``make_model(seed)`` for each seed, keeping each one's random streams as its build left them.

        :param make_model: Builds the model of a seed, e.g. ``lambda s: DDPG("ParamTanhPolicy", env_id, seed=s)``
        :param seeds: The seeds, distinct
        :param batched_actions: As in the constructor
        :param tune_allocator: As in the constructor
        :param batched_collection: As in the constructor
        :raises ValueError: if ``seeds`` is empty or repeats a seed, or if the models' settings differ (naming the
            setting and the seeds)
        """
        seeds = list(seeds)
        if not seeds or len(set(seeds)) != len(seeds):
            raise ValueError(f"seeds must be one or more distinct seeds, got {seeds!r}")
        streams = SeedStreams()
        models = []
        with SeedStreams.kept():  # the caller's streams are as they were afterwards
            for seed in seeds:
                models.append(make_model(seed))
                streams.capture()
        check_models(models, [f"seed {seed}" for seed in seeds])
        return cls(models, streams, batched_actions, tune_allocator, batched_collection)

    def learn(
        self,
        total_timesteps: int,
        callbacks: Sequence[MaybeCallback] | None = None,
        log_interval: int = 4,
        tb_log_name: str | Sequence[str] = "run",
        reset_num_timesteps: bool = True,
    ) -> list[OffPolicyAlgorithm]:
        """``model.learn(total_timesteps, callbacks[i], ...)`` for every model, together; returns the models.

        :param total_timesteps: Steps per seed
        :param callbacks: One callback (or list, or None) per model
        :param log_interval: Episodes between two log dumps, as in ``learn``
        :param tb_log_name: TensorBoard run name, as in ``learn``, or one per model
        :param reset_num_timesteps: As in ``learn``
        :raises ValueError: if ``callbacks`` does not hold one entry per model
        """
        n = len(self.models)
        given: list[MaybeCallback] = list(callbacks) if callbacks is not None else [None] * n
        if len(given) != n:
            raise ValueError(f"callbacks must hold one entry per model ({n}), got {len(given)}")
        names = [tb_log_name] * n if isinstance(tb_log_name, str) else list(tb_log_name)
        if len(names) != n:
            raise ValueError(f"tb_log_name must be one name or one per model ({n}), got {len(names)}")
        if self.tune_allocator:
            keep_freed_memory()
        with SeedStreams.kept():
            self._learn(total_timesteps, given, log_interval, names, reset_num_timesteps)
        return self.models

    def _learn(
        self,
        total_timesteps: int,
        callbacks: list[MaybeCallback],
        log_interval: int,
        tb_log_names: list[str],
        reset_num_timesteps: bool,
    ) -> None:
        n = len(self.models)
        totals: list[int] = []
        lists: list[BaseCallback] = []
        for i, model in enumerate(self.models):
            with self.streams.active(i):
                total, callback = model._setup_learn(
                    total_timesteps, callbacks[i], reset_num_timesteps, tb_log_names[i]
                )
                callback.on_training_start(locals(), globals())
            totals.append(total)
            lists.append(callback)
        active = list(range(n))
        group = make_group(self.models, self.streams)
        samplers = [warmup_sampler(model.action_space) for model in self.models] if self.batched_collection else []
        try:
            while True:
                done = {i for i in active if self.models[i].num_timesteps >= totals[i]}
                if done:
                    active = [i for i in active if i not in done]
                    if not active:
                        break
                    group = self._restack(group, active)
                models = [self.models[i] for i in active]
                if self.batched_actions:
                    batched = self._batched(group, active, samplers)
                    stopped = collect(
                        models,
                        active,
                        self.streams,
                        [lists[i] for i in active],
                        group.step_actions,
                        log_interval,
                        batched,
                    )
                else:
                    stopped = self._collect(active, lists, log_interval)
                if stopped:  # as learn does: a model whose callback stopped it does not train again
                    active = [i for i in active if i not in stopped]
                    if not active:
                        break
                    group = self._restack(group, active)
                first = self.models[active[0]]
                if first.num_timesteps > 0 and first.num_timesteps > first.learning_starts and first.gradient_steps > 0:
                    group.train(first.gradient_steps, first.batch_size)
        finally:
            group.close()
        for i, callback in enumerate(lists):
            with self.streams.active(i):
                callback.on_training_end()

    def _batched(self, group: StackedGroup, active: list[int], samplers: list[Sampler]) -> BatchedSteps | None:
        """What batched collection needs of ``group`` (the ``active`` seeds), or None where it does not apply."""
        if not (self.batched_collection and group.deterministic_actions):
            return None
        if self._batched_for is not group:  # checked once per group: the models' settings do not change
            models = [self.models[i] for i in active]
            self._batched_steps = (
                BatchedSteps(group.predicted_actions, [samplers[i] for i in active])
                if batched_collection(models)
                else None
            )
            self._batched_for = group
        return self._batched_steps

    def _restack(self, group: StackedGroup, active: list[int]) -> StackedGroup:
        """The group of the ``active`` seeds, from the models as ``group`` leaves them."""
        group.close()
        return make_group([self.models[i] for i in active], self.streams, active)

    def _collect(self, active: list[int], callbacks: list[BaseCallback], log_interval: int) -> set[int]:
        """Each active model's rollout by SB3's own ``collect_rollouts``; returns the seeds whose callback stopped."""
        stopped: set[int] = set()
        for i in active:
            model = self.models[i]
            with self.streams.active(i):
                rollout = model.collect_rollouts(
                    model.env,  # type: ignore[arg-type]
                    train_freq=model.train_freq,  # type: ignore[arg-type]
                    action_noise=model.action_noise,
                    callback=callbacks[i],
                    learning_starts=model.learning_starts,
                    replay_buffer=model.replay_buffer,  # type: ignore[arg-type]
                    log_interval=log_interval,
                )
            if not rollout.continue_training:
                stopped.add(i)
        return stopped
