"""Named settings for ``sb3-paramact adapt``: ``default`` (the documented defaults), ``quick`` (a smoke test) and
``paper-lite-40`` (the declared design on ``results/paper-lite``'s 40 LunarLander seeds)."""

from __future__ import annotations

from dataclasses import dataclass

from sb3_paramact.experiments.common.presets import Preset


@dataclass(frozen=True)
class AdaptPreset(Preset):
    """A :class:`~sb3_paramact.experiments.common.presets.Preset` with ``adapt``'s fine-tuning recipe.

    :param adapt_learning_rate: Learning rate of every optimizer while adapting; None: the model's own
    :param critic_warmup: First adaptation steps in which only the critic learns (0: none)
    :param test_episodes: Fresh test episodes per evaluation (``adapt``'s own seeds); None: ``eval_episodes`` of
        ``compare``'s test episodes
    :param control: Whether to add the control arms: the same fine-tuning with the actuator unchanged
    """

    adapt_learning_rate: float | None = None
    critic_warmup: int = 0
    test_episodes: int | None = None
    control: bool = False


PRESETS: dict[str, AdaptPreset] = {
    "default": AdaptPreset(
        description="the registry's training budget, then 5000 adaptation steps evaluated every 1000 "
        "(10 test episodes), seeds 1,2,3",
        seeds=(1, 2, 3),
        eval_episodes=10,
        max_steps=None,
        adapt_steps=5000,
        eval_every=1000,
        adapt_learning_starts=500,
    ),
    "quick": AdaptPreset(
        description="a tiny run for tests and a first look (its numbers mean nothing)",
        seeds=(1,),
        n_timesteps=300,
        eval_episodes=2,
        max_steps=None,
        adapt_steps=200,
        eval_every=100,
        adapt_learning_starts=50,
        overrides={"learning_starts": 100, "batch_size": 64, "policy_kwargs": {"net_arch": [16]}},
    ),
    "paper-lite-40": AdaptPreset(
        description="the declared design (issue 47), for --models-from results/paper-lite: every seed of the "
        "grid, 5000 adaptation steps at learning rate 1e-4 of which the first 1500 train the critic only, 100 "
        "fresh test episodes per evaluation, control arms; about 10 core-hours for 40 seeds of both heads (6 to 16 "
        "as the test episodes run short or to 1000 steps; measured: 8.4 ms per adaptation step, 0.33 ms per "
        "test-episode step)",
        seeds=tuple(range(40)),
        eval_episodes=100,
        max_steps=None,
        adapt_steps=5000,
        eval_every=1000,
        adapt_learning_starts=500,
        adapt_learning_rate=1e-4,
        critic_warmup=1500,
        test_episodes=100,
        control=True,
    ),
}
