"""Building what rl-zoo3 builds from settings: the model, its action noise and callbacks, and a dry run of them."""

from __future__ import annotations

import copy
import inspect
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import VecEnv

from sb3_paramact.common.extras import require_env
from sb3_paramact.zoo.settings import (
    ALGO_CLASSES,
    NOISE_KEYS,
    ZOO_ONLY_KEYS,
    _check_callback,
    _check_noise,
    _import_dotted,
    _policy_class,
    replay_buffer_class,
    validated,
)


def make_action_noise(
    noise_type: str | None, noise_std: float | None, action_space: spaces.Space
) -> ActionNoise | None:
    """Build rl-zoo3's action noise for ``noise_type``, with standard deviation ``noise_std`` per action dimension.

    :param noise_type: ``"normal"``, ``"ornstein-uhlenbeck"`` or None (no noise)
    :param noise_std: Standard deviation, in the [-1, 1] space of the squashed action
    :param action_space: The env's action space (a ``Box``)
    """
    if noise_type is None:
        return None
    _check_noise({"noise_type": noise_type, "noise_std": noise_std})
    if not isinstance(action_space, spaces.Box):
        raise TypeError(f"action noise needs a Box action space, got {action_space}")
    n_actions = int(np.prod(action_space.shape))
    mean, sigma = np.zeros(n_actions), float(noise_std) * np.ones(n_actions)  # type: ignore[arg-type]
    if noise_type == "normal":
        return NormalActionNoise(mean=mean, sigma=sigma)
    return OrnsteinUhlenbeckActionNoise(mean=mean, sigma=sigma)


def build_model(
    algo: str,
    env: gym.Env | VecEnv | str,
    settings: dict[str, Any],
    *,
    seed: int | None = None,
    tensorboard_log: str | None = None,
    verbose: int = 0,
    device: str = "cpu",
) -> Any:
    """Build the SB3 model that rl-zoo3 would build from ``settings`` (e.g. from :func:`load_hyperparams`).

    ``noise_type``/``noise_std`` become the ``action_noise``; the rl-zoo3 keys of :data:`ZOO_ONLY_KEYS` are
    ignored (the run length and callbacks are the caller's, see :func:`build_callbacks`; the environment is
    built by the caller, except that ``env_kwargs`` is used when ``env`` is an env id).

    :param algo: One of :data:`KNOWN_ALGOS`
    :param env: The environment, or an env id to ``gym.make``
    :param settings: rl-zoo3-style settings: a :class:`Settings` of ``algo`` is taken as it is, anything
        else validated first
    :param seed: Seed of the model
    :param tensorboard_log: TensorBoard log folder, or None
    :param verbose: Verbosity of the model
    :param device: Torch device of the model
    :return: The model, an instance of ``ALGO_CLASSES[algo]``
    :raises ValueError: for settings keys or values the algorithm does not understand
    """
    settings = validated(algo, settings)
    if isinstance(env, str):
        env = gym.make(env, **(settings.get("env_kwargs") or {}))
    action_noise = make_action_noise(settings.get("noise_type"), settings.get("noise_std"), env.action_space)
    # A copy: SB3 keeps (and may change) what it is given, policy_kwargs included; the settings stay as checked.
    kwargs = copy.deepcopy({key: value for key, value in settings.items() if key not in ZOO_ONLY_KEYS | NOISE_KEYS})
    policy = kwargs.pop("policy")
    if isinstance(policy, str) and "." in policy:
        policy = _policy_class(algo, policy)
    learning_rate = kwargs.get("learning_rate")
    if isinstance(learning_rate, str):
        kwargs["learning_rate"] = LinearSchedule(float(learning_rate[len("lin_") :]), 0.0, 1.0)
    if "replay_buffer_class" in kwargs:
        kwargs["replay_buffer_class"] = replay_buffer_class(kwargs["replay_buffer_class"])
    if isinstance(kwargs.get("train_freq"), list):
        kwargs["train_freq"] = tuple(kwargs["train_freq"])
    return ALGO_CLASSES[algo](
        policy,
        env,
        action_noise=action_noise,
        seed=seed,
        tensorboard_log=tensorboard_log,
        verbose=verbose,
        device=device,
        **kwargs,
    )


def build_callbacks(settings: dict[str, Any]) -> list[BaseCallback]:
    """Instantiate the ``callback`` entry of ``settings`` as rl-zoo3 does.

    The entry is a dotted class path, or a list of paths and ``{dotted.Class: {kwargs}}`` mappings.

    :param settings: rl-zoo3-style settings; no ``callback`` key (or None) gives no callbacks
    :raises ValueError: if the entry is malformed or a class cannot be imported
    :raises TypeError: if a class is not a ``BaseCallback``
    """
    entry = settings.get("callback")
    if entry is None:
        return []
    _check_callback(entry)
    callbacks: list[BaseCallback] = []
    for item in entry if isinstance(entry, list) else [entry]:
        if isinstance(item, BaseCallback):
            callbacks.append(item)
            continue
        name, kwargs = next(iter(item.items())) if isinstance(item, dict) else (item, None)
        callback_class = _import_dotted(name, "callback")
        if not issubclass(callback_class, BaseCallback):
            raise TypeError(f"callback {name!r} is not a stable_baselines3 BaseCallback")
        callbacks.append(callback_class(**copy.deepcopy(kwargs or {})))
    return callbacks


#: The observation keys of a goal-conditioned env, which SB3's ``HerReplayBuffer`` reads.
GOAL_KEYS: frozenset[str] = frozenset({"observation", "achieved_goal", "desired_goal"})


def _check_buffer_fits(value: Any, env_id: str, observation_space: spaces.Space) -> None:
    """Refuse a replay buffer that cannot store ``env_id``'s observations (SB3 asserts it deep in the build)."""
    from stable_baselines3.common.buffers import DictReplayBuffer
    from stable_baselines3.her import HerReplayBuffer

    klass = replay_buffer_class(value)
    if klass is None:
        return
    is_dict = isinstance(observation_space, spaces.Dict)
    keys = set(observation_space.spaces) if isinstance(observation_space, spaces.Dict) else set()
    if issubclass(klass, HerReplayBuffer) and not keys >= GOAL_KEYS:
        raise ValueError(
            f"replay_buffer_class={klass.__name__} needs a goal-conditioned env (a Dict observation space with keys "
            f"{sorted(GOAL_KEYS)}); {env_id} observes {observation_space}"
        )
    if issubclass(klass, DictReplayBuffer) != is_dict:
        raise ValueError(
            f"replay_buffer_class={klass.__name__} does not fit {env_id}'s observations ({observation_space}): a Dict "
            "observation space needs a DictReplayBuffer, any other a ReplayBuffer that is not one"
        )


def check_buildable(algo: str, env_id: str, settings: dict[str, Any]) -> None:
    """Build, once and cheaply, what a run of ``settings`` would build: the policy, the callbacks, the noise.

    Meant for experiment drivers, before a grid starts, so that a bad setting fails in one line instead
    of inside every run.

    :param algo: One of :data:`KNOWN_ALGOS`
    :param env_id: The env id (made with ``settings["env_kwargs"]``)
    :param settings: Settings (a :class:`Settings` of ``algo`` is taken as it is); ``n_timesteps`` is the budget
    :raises ValueError: naming the setting that cannot be built
    :raises MissingExtraError: if the env needs a package that is not installed (Box2D)
    """
    settings = validated(algo, settings)
    budget = settings.get("n_timesteps")
    default = inspect.signature(ALGO_CLASSES[algo].__init__).parameters.get("learning_starts")
    starts = settings.get("learning_starts", None if default is None else default.default)
    if budget is not None and starts is not None and starts >= budget:
        raise ValueError(
            f"learning_starts={starts} is not below the training budget n_timesteps={budget}: nothing would be "
            "trained; lower learning_starts or raise n_timesteps"
        )
    require_env(env_id)
    try:
        env = gym.make(env_id, **(settings.get("env_kwargs") or {}))
    except Exception as error:
        raise ValueError(
            f"env {env_id!r} with env_kwargs={settings.get('env_kwargs')!r} cannot be made: {error}"
        ) from None
    try:
        _check_buffer_fits(settings.get("replay_buffer_class"), env_id, env.observation_space)
        make_action_noise(settings.get("noise_type"), settings.get("noise_std"), env.action_space)
        policy_class = _policy_class(algo, settings["policy"])
        try:
            policy_class(env.observation_space, env.action_space, lambda _: 1e-3, **settings["policy_kwargs"])
        except (TypeError, ValueError, AssertionError, RuntimeError) as error:
            raise ValueError(
                f"policy_kwargs={settings['policy_kwargs']!r} for {policy_class.__name__}: {error}"
            ) from None
        try:
            build_callbacks(settings)
        except (TypeError, ValueError) as error:
            raise ValueError(f"callback={settings.get('callback')!r}: {error}") from None
    finally:
        env.close()
