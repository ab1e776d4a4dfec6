"""``adapt``'s configuration: the command line checked step by step into one :class:`AdaptConfig`; nothing trains."""

from __future__ import annotations

import argparse
from collections.abc import Collection
from pathlib import Path
from typing import Any

import gymnasium as gym

from sb3_paramact.algorithms import policy_variant
from sb3_paramact.common.extras import require_env
from sb3_paramact.common.safe_load import file_algorithms
from sb3_paramact.common.wrappers import ActuatorResponseWrapper, parse_per_actuator
from sb3_paramact.experiments.adapt.adapt_config import AdaptConfig
from sb3_paramact.experiments.adapt.presets import PRESETS, AdaptPreset
from sb3_paramact.experiments.common.options import parse_variants
from sb3_paramact.experiments.common.records import COMPARE_RECORD_KIND, check_folder_of, open_compare_store
from sb3_paramact.experiments.common.run_settings import SettingSources, resolve_settings
from sb3_paramact.experiments.common.seeds import ADAPT_TEST_SEED_BASE, TEST_SEED_BASE
from sb3_paramact.experiments.compare.spec import RunSpec
from sb3_paramact.heads.options import HEAD_VARIANTS
from sb3_paramact.zoo.building import check_buildable
from sb3_paramact.zoo.registry import known_envs
from sb3_paramact.zoo.settings import ALGO_CLASSES

#: The rl-zoo3 wrapping keys ``adapt`` applies: ``n_envs`` (the pre-training's envs); the rest are refused.
APPLIED_WRAPPING_KEYS: tuple[str, ...] = ("n_envs",)
#: The settings that adapting a given model (``--model``, ``--models-from``) reads; the rest are the model's own.
GIVEN_MODEL_KEYS: tuple[str, ...] = ("noise_type", "noise_std", "env_kwargs")
#: The actuator-change options, as ``ActuatorResponseWrapper`` arguments.
RESPONSE_OPTIONS: tuple[str, ...] = ("gain", "bias", "deadzone", "saturation", "time_constant")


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


def _checked_variant(path: Path, algo: str, probe: gym.Env, option: str = "--model") -> str:
    """The variant of the model file ``path``, after checking it against ``--algo`` and ``--env``."""
    if not Path(path).is_file():
        raise ValueError(f"{option} {str(path)!r} is not a file")
    held = file_algorithms(path, ALGO_CLASSES)  # read off the file without unpickling it
    if held and algo not in held:
        raise ValueError(f"{option} {str(path)!r} is a {' or '.join(held)} model, not --algo {algo}")
    try:
        model = ALGO_CLASSES[algo].load(path, device="cpu")
    except Exception as error:
        raise ValueError(f"{option} {str(path)!r} cannot be loaded as a {algo} model: {error}") from None
    if algo_of(model) != algo:
        raise ValueError(f"{option} {str(path)!r} is a {algo_of(model)} model, not --algo {algo}")
    for what in ("observation_space", "action_space"):
        if getattr(model, what) != getattr(probe, what):
            raise ValueError(
                f"{option} {str(path)!r} was trained with {what} {getattr(model, what)}, but --env "
                f"{probe.spec.id if probe.spec else probe} has {getattr(probe, what)}"
            )
    return policy_variant(model.policy)


def _given_models(paths: list[Path], algo: str, probe: gym.Env) -> dict[str, str]:
    """Variant -> resolved path of each ``--model``, each checked against ``--algo`` and ``--env``."""
    models: dict[str, str] = {}
    for path in paths:
        variant = _checked_variant(path, algo, probe)
        if variant in models:
            raise ValueError(f"--model has two {variant!r} models: {models[variant]} and {path}")
        models[variant] = str(Path(path).resolve())
    return models


def _grid_models(
    directory: Path, algo: str, probe: gym.Env, used: set[int] | None = None
) -> dict[str, dict[str, dict[str, str]]]:
    """Variant -> seed -> best model of every finished ``compare`` run of ``algo`` on ``--env`` in ``directory``,
    named by its path relative to ``directory`` (``file``) and its SHA-256 as the run's record vouches for it,
    so that a configuration says the same on every machine and in every clone.

    :param used: Filled with the reset seeds of the episodes that selected and tested those runs' models
    :raises ValueError: if the folder holds no such run, or two runs of one variant and seed (two budgets)
    """
    option = f"--models-from {str(directory)!r}"
    if not (Path(directory) / "records").is_dir():
        raise ValueError(f"{option} is not a compare output folder (it has no records/)")
    check_folder_of(Path(directory), "compare", "--models-from")
    env_id = probe.spec.id if probe.spec else str(probe)
    found: dict[str, dict[str, dict[str, str]]] = {}
    store = open_compare_store(Path(directory))
    for record in store.records():
        config = record["config"]
        if record["kind"] != COMPARE_RECORD_KIND or config["algo"] != algo or config["env_id"] != env_id:
            continue
        variant, seed = config["variant"], str(config["seed"])
        if variant not in HEAD_VARIANTS:
            continue
        try:
            best = store.artifact(record, "best_model.zip")
        except FileNotFoundError as error:
            raise ValueError(f"{option}: {error}") from None
        if best is None:
            continue
        relative = best.relative_to(store.root).as_posix()
        if seed in found.get(variant, {}):
            first = found[variant][seed]["file"]
            raise ValueError(f"{option} has two {variant!r} runs of seed {seed}: {first} and {relative}")
        if _checked_variant(best, algo, probe, option) != variant:
            raise ValueError(f"{option}: {best} is not a {variant!r} model, as its record says")
        digest = {**record["files"], **record.get("artifacts", {})}[relative]
        if used is not None:
            spec = RunSpec.from_dict(config)  # compare's own rule for the seeds of its episodes
            used.update(spec.eval_seeds, spec.test_seeds)
        found.setdefault(variant, {})[seed] = {"file": relative, "sha256": digest}
    if not found:
        raise ValueError(f"{option} has no finished {algo} runs on {env_id} of the variants {list(HEAD_VARIANTS)}")
    return found


def _grid_seeds(grid: dict[str, dict[str, Any]], variants: list[str], seeds: tuple[int, ...] | None) -> list[int]:
    """The seeds to adapt: those asked for (each must have a model of every variant), else all that have."""
    common = set.intersection(*(set(grid.get(v, {})) for v in variants))
    if seeds is None:
        if not common:
            raise ValueError(f"--models-from has no seed with a finished run of every variant {variants}")
        return sorted(int(seed) for seed in common)
    missing = sorted(seed for seed in seeds if str(seed) not in common)
    if missing:
        raise ValueError(f"--seeds {missing} have no finished run of every variant {variants} in --models-from")
    return list(seeds)


def _variants(args: argparse.Namespace, models: Collection[str]) -> list[str]:
    if args.variants is None:
        return [v for v in HEAD_VARIANTS if v in models] if models else list(HEAD_VARIANTS)
    variants = list(parse_variants(args.variants, list(HEAD_VARIANTS)))
    if models and set(variants) != set(models):
        raise ValueError(f"--variants {variants} does not match the variants of the models given {sorted(models)}")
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
    "adapt_learning_rate",
    "critic_warmup",
    "test_episodes",
    "control",
)


def _preset(args: argparse.Namespace) -> AdaptPreset:
    preset = PRESETS[args.preset].changed_by(args, PRESET_OPTIONS)
    assert isinstance(preset, AdaptPreset)  # dataclasses.replace keeps the class
    return preset


def older_layout(config: dict[str, Any]) -> bool:
    """Whether ``config`` is of the older layout, which names ``--models-from``'s models by absolute path."""
    return any(isinstance(entry, str) for seeds in config.get("grid_models", {}).values() for entry in seeds.values())


def _refuse_pretraining_settings(args: argparse.Namespace, option: str) -> None:
    """Refuse the ``--set`` keys and ``--n-timesteps`` that only pre-training reads, when ``option`` gives models."""
    unused = sorted({key for key, _ in args.overrides} - set(GIVEN_MODEL_KEYS))
    if args.n_timesteps is not None:
        unused.insert(0, "--n-timesteps")
    if unused:
        raise ValueError(
            f"{option} gives trained models, adapted as they were saved: {unused} would not be used (they set up "
            f"pre-training); with {option} only --set {', '.join(GIVEN_MODEL_KEYS)} apply"
        )


def resolve_config(args: argparse.Namespace) -> AdaptConfig:
    """Check every option and return the experiment's configuration, resolved once; nothing is trained here.

    :raises ValueError: naming the bad option and the valid choices
    :raises MissingExtraError: if ``--env`` needs a package that is not installed (Box2D)
    """
    preset = _preset(args)
    sources = SettingSources.of(preset, dict(args.overrides), args.n_timesteps, APPLIED_WRAPPING_KEYS)
    algo, env_id = preset.algo, args.env
    registered = known_envs(algo)
    if args.model and args.models_from:
        raise ValueError("give --model or --models-from, not both")
    if args.model is None and args.models_from is None and env_id not in registered:
        raise ValueError(f"--env must be one of {registered} for {algo} (or give --model), got {env_id!r}")
    require_env(env_id)
    try:
        probe = gym.make(env_id)
    except gym.error.Error as error:
        raise ValueError(f"--env {env_id!r} is not a gymnasium environment: {error}") from error
    try:
        response = _response(args, probe)
        models = _given_models(args.model or [], algo, probe)
        grid_seeds: set[int] = set()
        grid = _grid_models(args.models_from, algo, probe, grid_seeds) if args.models_from else {}
    finally:
        probe.close()
    if models or grid:
        _refuse_pretraining_settings(args, "--model" if models else "--models-from")
    if preset.eval_every > preset.adapt_steps:
        raise ValueError(f"--eval-every ({preset.eval_every}) must not exceed --adapt-steps ({preset.adapt_steps})")
    _check_recipe(preset)
    episodes, test_seeds = _test_episodes(args, preset)
    if preset.test_episodes is not None and grid_seeds & set(test_seeds):
        raise ValueError(f"--test-episodes' seeds {_span(test_seeds)} overlap the episodes of --models-from's runs")
    variants = _variants(args, set(models) | set(grid))
    seeds = _grid_seeds(grid, variants, args.seeds) if grid else list(preset.seeds)

    settings: dict[str, dict[str, Any]] = {}
    if env_id in registered:
        for variant in variants:
            settings[variant] = resolve_settings(sources, env_id, variant)
            if variant not in models and variant not in grid:
                check_buildable(algo, env_id, settings[variant])
    elif dict(args.overrides) or args.n_timesteps:
        raise ValueError(f"--set and --n-timesteps need an env of the registry: {registered}")
    spec_steps = gym.spec(env_id).max_episode_steps
    return AdaptConfig(
        algo=algo,
        env=env_id,
        variants=tuple(variants),
        seeds=tuple(seeds),
        models=models,
        settings=settings,
        response=response,
        adapt_steps=preset.adapt_steps,
        eval_every=preset.eval_every,
        eval_steps=tuple(eval_points(preset.adapt_steps, preset.eval_every)),
        adapt_learning_starts=preset.adapt_learning_starts,
        eval_episodes=episodes,
        eval_seeds=test_seeds,
        max_steps=preset.max_steps or spec_steps or 1000,
        preset=args.preset,
        # Only the models adapted: the folder may hold more seeds, and gain more later.
        grid_models={v: {str(s): grid[v][str(s)] for s in seeds} for v in variants} if grid else None,
        adapt_learning_rate=preset.adapt_learning_rate,
        critic_warmup=preset.critic_warmup,
        control=preset.control,
        fresh_test_episodes=preset.test_episodes is not None,
    )


def _check_recipe(preset: AdaptPreset) -> None:
    """Refuse a critic warm-up that would do nothing (no update before it) or hold the actor throughout."""
    warmup, starts, steps = preset.critic_warmup, preset.adapt_learning_starts, preset.adapt_steps
    if warmup and not starts < warmup < steps:
        raise ValueError(
            f"--critic-warmup ({warmup}) must exceed --adapt-learning-starts ({starts}), where updates begin, and "
            f"stay below --adapt-steps ({steps}), or be 0 (none)"
        )


def _test_episodes(args: argparse.Namespace, preset: AdaptPreset) -> tuple[int, tuple[int, ...]]:
    """The episodes of each evaluation and their reset seeds.

    ``--test-episodes N``: ``adapt``'s own seeds ``ADAPT_TEST_SEED_BASE + j``, which no compare run selected or
    tested on. Else ``--eval-episodes`` of compare's test seeds, not its checkpoint-selection ones: a grid's best
    model scores high on those.
    """
    if preset.test_episodes is None:
        return preset.eval_episodes, tuple(TEST_SEED_BASE + i for i in range(preset.eval_episodes))
    if args.eval_episodes is not None:
        raise ValueError(
            f"give --test-episodes (fresh episodes; {preset.test_episodes} with --preset {args.preset}) or "
            "--eval-episodes (compare's test episodes), not both"
        )
    return preset.test_episodes, tuple(ADAPT_TEST_SEED_BASE + j for j in range(preset.test_episodes))


def _span(seeds: tuple[int, ...]) -> str:
    return f"{seeds[0]}..{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])
