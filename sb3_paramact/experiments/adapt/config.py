"""``adapt``'s configuration: the command line checked step by step into one JSON-able dict; nothing trains."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import gymnasium as gym

from sb3_paramact.experiments.adapt.presets import PRESETS
from sb3_paramact.experiments.common.options import parse_variants
from sb3_paramact.experiments.common.presets import Preset
from sb3_paramact.experiments.common.seeds import EVAL_SEED_BASE
from sb3_paramact.policies import VARIANTS
from sb3_paramact.registry import ALGO_CLASSES, check_buildable, known_envs, load_hyperparams
from sb3_paramact.wrappers import ActuatorResponseWrapper, parse_per_actuator

#: The actuator-change options, as ``ActuatorResponseWrapper`` arguments.
RESPONSE_OPTIONS: tuple[str, ...] = ("gain", "bias", "deadzone", "saturation", "time_constant")


def variant_of(model: Any) -> str:
    """The variant (``"param"`` or ``"classic"``) of a model, from its policy's registered name.

    :raises ValueError: for a policy of neither kind
    """
    names = [name for name, cls in model.policy_aliases.items() if cls is type(model.policy)]
    for variant, policy in VARIANTS.items():
        if any(name.endswith(policy) for name in names):
            return variant
    raise ValueError(
        f"the model's policy {type(model.policy).__name__} is neither a ParamTanh nor a ClassicTanh policy "
        f"(the forms {sorted(VARIANTS.values())} of its algorithm)"
    )


def algo_of(model: Any) -> str:
    """The registry name of a model's algorithm; a TD3 file with DDPG's settings (one critic, no policy delay,
    no target smoothing: what ``TD3.load`` makes of a DDPG file) is ``"ddpg"``."""
    exact = [name for name, cls in ALGO_CLASSES.items() if type(model) is cls]
    name = exact[0] if exact else type(model).__name__.lower()
    if name in ("td3", "ddpg"):
        n_critics = getattr(model.critic, "n_critics", None)
        ddpg_like = model.policy_delay == 1 and model.target_noise_clip == 0.0 and n_critics == 1
        return "ddpg" if ddpg_like else "td3"
    return name


def eval_points(adapt_steps: int, eval_every: int) -> list[int]:
    """Adaptation steps at which the fine-tuned models are evaluated: every ``eval_every``, and the last."""
    points = list(range(eval_every, adapt_steps + 1, eval_every))
    return points if points[-1] == adapt_steps else [*points, adapt_steps]


def _response(args: argparse.Namespace, probe: gym.Env) -> dict[str, Any]:
    response: dict[str, Any] = {}
    for name in RESPONSE_OPTIONS:
        text = getattr(args, name)
        if text is not None:
            response[name] = parse_per_actuator(text, "--" + name.replace("_", "-"))
    if not response:
        raise ValueError(
            "give the actuator change with at least one of "
            + ", ".join("--" + n.replace("_", "-") for n in RESPONSE_OPTIONS)
        )
    ActuatorResponseWrapper(probe, **response)  # validates the change against the action space
    return response


def _given_models(paths: list[Path], algo: str, probe: gym.Env) -> dict[str, str]:
    """Variant -> resolved path of each ``--model``, each checked against ``--algo`` and ``--env``."""
    models: dict[str, str] = {}
    for path in paths:
        if not Path(path).is_file():
            raise ValueError(f"--model {str(path)!r} is not a file")
        try:
            model = ALGO_CLASSES[algo].load(path, device="cpu")
        except Exception as error:
            raise ValueError(f"--model {str(path)!r} cannot be loaded as a {algo} model: {error}") from None
        if algo_of(model) != algo:
            raise ValueError(f"--model {str(path)!r} is a {algo_of(model)} model, not --algo {algo}")
        for what in ("observation_space", "action_space"):
            if getattr(model, what) != getattr(probe, what):
                raise ValueError(
                    f"--model {str(path)!r} was trained with {what} {getattr(model, what)}, but --env "
                    f"{probe.spec.id if probe.spec else probe} has {getattr(probe, what)}"
                )
        variant = variant_of(model)
        if variant in models:
            raise ValueError(f"--model has two {variant!r} models: {models[variant]} and {path}")
        models[variant] = str(Path(path).resolve())
    return models


def _variants(args: argparse.Namespace, models: dict[str, str]) -> list[str]:
    if args.variants is None:
        return [v for v in VARIANTS if v in models] if models else list(VARIANTS)
    variants = list(parse_variants(args.variants, list(VARIANTS)))
    if models and set(variants) != set(models):
        raise ValueError(f"--variants {variants} does not match the variants of --model {sorted(models)}")
    return variants


#: The preset fields that command-line options of the same name replace.
PRESET_OPTIONS: tuple[str, ...] = (
    "algo",
    "seeds",
    "n_timesteps",
    "eval_episodes",
    "max_steps",
    "adapt_steps",
    "eval_every",
    "adapt_learning_starts",
)


def _preset(args: argparse.Namespace) -> Preset:
    return PRESETS[args.preset].changed_by(args, PRESET_OPTIONS)


def resolve_config(args: argparse.Namespace) -> dict[str, Any]:
    """Check every option and return the run's full configuration (JSON-able); nothing is trained here.

    :raises ValueError: naming the bad option and the valid choices
    """
    preset = _preset(args)
    algo, env_id = preset.algo, args.env
    registered = known_envs(algo)
    if args.model is None and env_id not in registered:
        raise ValueError(f"--env must be one of {registered} for {algo} (or give --model), got {env_id!r}")
    try:
        probe = gym.make(env_id)
    except gym.error.Error as error:
        raise ValueError(f"--env {env_id!r} is not a gymnasium environment: {error}") from error
    try:
        response = _response(args, probe)
        models = _given_models(args.model or [], algo, probe)
    finally:
        probe.close()
    if preset.eval_every > preset.adapt_steps:
        raise ValueError(f"--eval-every ({preset.eval_every}) must not exceed --adapt-steps ({preset.adapt_steps})")
    variants = _variants(args, models)

    overrides = {**preset.overrides, **dict(args.overrides)}
    if preset.n_timesteps is not None:
        overrides["n_timesteps"] = preset.n_timesteps
    settings: dict[str, dict[str, Any]] = {}
    if env_id in registered:
        for variant in variants:
            settings[variant] = load_hyperparams(algo, env_id, variant, overrides)
            if variant not in models:
                check_buildable(algo, env_id, settings[variant])
    elif dict(args.overrides) or args.n_timesteps:
        raise ValueError(f"--set and --n-timesteps need an env of the registry: {registered}")
    spec_steps = gym.spec(env_id).max_episode_steps
    return {
        "algo": algo,
        "env": env_id,
        "variants": variants,
        "seeds": list(preset.seeds),
        "models": models,
        "settings": settings,
        "response": response,
        "adapt_steps": preset.adapt_steps,
        "eval_every": preset.eval_every,
        "eval_steps": eval_points(preset.adapt_steps, preset.eval_every),
        "adapt_learning_starts": preset.adapt_learning_starts,
        "eval_episodes": preset.eval_episodes,
        "eval_seeds": [EVAL_SEED_BASE + i for i in range(preset.eval_episodes)],
        "max_steps": preset.max_steps or spec_steps or 1000,
        "preset": args.preset,
    }
