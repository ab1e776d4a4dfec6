"""The private names of SB3, sb3-contrib and rl-zoo3 that this package touches, in one place.

:data:`PRIVATE_NAMES` lists every one, with the class that owns it. ``tests/test_sb3_compat.py`` finds
each private name the package's code uses that those libraries also use, and fails on one not listed; it also
checks that every listed name still exists in the installed versions.
The callable ones called from here go through :func:`require`: if a release renames or changes one, it raises
an error that says which member and what to do, instead of a confusing failure deep inside a run.
"""

from __future__ import annotations

import copy
import functools
import inspect
import io
from typing import Any, TypeVar

import torch as th
from gymnasium import Env
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.distributions import Distribution
from stable_baselines3.common.logger import HumanOutputFormat
from stable_baselines3.common.policies import BaseModel
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.vec_env import VecEnv
from torch import nn

ModuleT = TypeVar("ModuleT", bound=nn.Module)

_BASE = "stable_baselines3.common.base_class.BaseAlgorithm"
_OFF_POLICY = "stable_baselines3.common.off_policy_algorithm.OffPolicyAlgorithm"
_CALLBACK = "stable_baselines3.common.callbacks.BaseCallback"

#: Private name -> the class that owns it (``module.Class``), and why the package touches it.
PRIVATE_NAMES: dict[str, tuple[str, str]] = {
    # Documented extension points: SB3's own subclasses and guides override these.
    "_build": ("stable_baselines3.td3.policies.TD3Policy", "the head policies build their actors"),
    "_get_constructor_parameters": ("stable_baselines3.common.policies.BaseModel", "head options survive save/load"),
    "_update_features_extractor": ("stable_baselines3.common.policies.BaseModel", "the actors' features"),
    "_setup_model": (_BASE, "the CAPS algorithms add their regulariser"),
    "_init_callback": (_CALLBACK, "the callbacks' hooks"),
    "_on_step": (_CALLBACK, "the callbacks' hooks"),
    "_on_training_start": (_CALLBACK, "the callbacks' hooks"),
    "_on_training_end": (_CALLBACK, "the callbacks' hooks"),
    # Internals: the CAPS training steps and the stacked engine follow SB3's own train() and collection.
    "_n_updates": (_BASE, "counted by the CAPS and stacked updates as SB3's train() counts it"),
    "_update_learning_rate": (_BASE, "the CAPS and stacked updates step the schedules as SB3's train() does"),
    "_vec_normalize_env": (_BASE, "replay samples normalised as SB3's train() normalises them"),
    "_setup_learn": (_BASE, "the stacked engine starts each model's learn()"),
    "_total_timesteps": (_BASE, "the stacked collection's progress"),
    "_update_current_progress_remaining": (_BASE, "the stacked collection's schedules"),
    "_update_info_buffer": (_BASE, "the stacked collection's episode statistics"),
    "_last_obs": (_BASE, "the stacked collection's observations"),
    "_last_original_obs": (_BASE, "the stacked collection's unnormalised observations, written as SB3 writes them"),
    "_episode_num": (_BASE, "the stacked collection's episode count"),
    "_sample_action": (_OFF_POLICY, "the stacked collection's exploration"),
    "_store_transition": (_OFF_POLICY, "the stacked collection's replay writes"),
    "_wrap_env": (_BASE, "a VecEnv as SB3's algorithms build it"),
    "_truncate": ("stable_baselines3.common.logger.HumanOutputFormat", "keys as SB3's stdout shows them"),
    "_hyperparams": ("rl_zoo3.exp_manager.ExperimentManager", "the tuner reads the run's preprocessed settings"),
}

#: Private member -> the parameters (after ``self``) this package calls it with.
PRIVATE_MEMBERS: dict[str, tuple[Any, str, tuple[str, ...]]] = {
    "BaseAlgorithm._wrap_env": (BaseAlgorithm, "_wrap_env", ("env", "verbose", "monitor_wrapper")),
    "HumanOutputFormat._truncate": (HumanOutputFormat, "_truncate", ("string",)),
    "BaseModel.extract_features": (BaseModel, "extract_features", ("obs", "features_extractor")),
    "BaseAlgorithm._setup_model": (BaseAlgorithm, "_setup_model", ()),
}


def require(name: str) -> Any:
    """The member ``name`` of :data:`PRIVATE_MEMBERS`, after checking it still takes what this package passes.

    :raises RuntimeError: naming the member, if the installed SB3 lacks it or changed its parameters
    """
    owner, attribute, expected = PRIVATE_MEMBERS[name]
    member = getattr(owner, attribute, None)
    if member is None:
        raise RuntimeError(f"stable-baselines3 no longer has {name}; sb3-paramact needs an update for this SB3")
    parameters = tuple(p for p in inspect.signature(member).parameters if p != "self")
    if parameters[: len(expected)] != expected:
        raise RuntimeError(
            f"stable-baselines3 changed {name}{parameters} (sb3-paramact expects {expected}); "
            "sb3-paramact needs an update for this SB3"
        )
    return member


def wrap_env(env: Env | VecEnv) -> VecEnv:
    """A ``VecEnv`` of ``env`` as SB3's algorithms build it (image transposition included), without ``Monitor``."""
    wrapped: VecEnv = require("BaseAlgorithm._wrap_env")(env, verbose=0, monitor_wrapper=False)
    return wrapped


def stdout_key(key: str) -> str:
    """``key`` as SB3's stdout table shows it (truncated to ``HumanOutputFormat.max_length``)."""
    human = HumanOutputFormat(io.StringIO())
    shown: str = require("HumanOutputFormat._truncate")(human, key)
    return shown


def stdout_key_length() -> int:
    """The longest key SB3's stdout table shows untruncated."""
    return int(HumanOutputFormat(io.StringIO()).max_length)


def _float64_features(model: BaseModel, obs: Any, features_extractor: nn.Module) -> th.Tensor:
    preprocessed = preprocess_obs(obs, model.observation_space, normalize_images=model.normalize_images)
    if isinstance(preprocessed, dict):
        return features_extractor({key: value.to(th.float64) for key, value in preprocessed.items()})
    return features_extractor(preprocessed.to(th.float64))


def keep_float64_observations(module: nn.Module) -> None:
    """Make every SB3 model in ``module`` feed its features extractor float64 observations.

    SB3's ``BaseModel.extract_features`` casts preprocessed observations to float32; a policy copied to
    float64 (for exact evaluation) needs them kept in float64.
    """
    require("BaseModel.extract_features")
    for sub in module.modules():
        if isinstance(sub, BaseModel):
            sub.extract_features = functools.partial(_float64_features, sub)  # type: ignore[method-assign]


def copy_without_samples(module: ModuleT) -> ModuleT:
    """A deep copy of ``module`` (a policy or an actor) without the state of its distributions' last samples.

    An SB3 distribution keeps the tensors of its last sample (gSDE's exploration matrix, the squash's ``k``
    and ``x0``, nested in a distribution that wraps another). After a training step whose last actor call
    kept its graph (CrossQ's delayed actor update, for one) they are still attached to it, and
    ``copy.deepcopy`` refuses such tensors; acting deterministically needs none of them, so the copy's
    distributions start without them.
    """
    memo: dict[int, Any] = {}
    pending: list[Any] = [getattr(m, "action_dist", None) for m in module.modules()]
    seen: set[int] = set()
    while pending:
        dist = pending.pop()
        if not isinstance(dist, Distribution) or id(dist) in seen:
            continue
        seen.add(id(dist))
        for value in vars(dist).values():
            if isinstance(value, th.distributions.Distribution) or (isinstance(value, th.Tensor) and not value.is_leaf):
                memo[id(value)] = None
            pending.append(value)
    return copy.deepcopy(module, memo)
